"""One experiment, end to end: a run folder, training, and the episode outputs.

:func:`run_experiment` is what a command line or a remote worker (a sweep's trial) calls: a
config and a folder in, the metrics out, the folder filled as ``python train.py`` fills it.
:func:`new_run` and :func:`resume_run` build the run (checking everything that can fail before
any training time is spent), and :func:`write_episode_outputs` writes the video and the Rerun
recordings of the trained policy.
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import asdict
from pathlib import Path
from typing import Any

from maze_mujoco.checkpoint import checkpoint_path, load_checkpoint
from maze_mujoco.config import TrainConfig, config_from_dict, preset_config, validate_config
from maze_mujoco.envs import make_env
from maze_mujoco.gl import check_gl
from maze_mujoco.layout import load_layout
from maze_mujoco.policy import Policy
from maze_mujoco.recording import record_episodes, record_training
from maze_mujoco.runs import (
    CONFIG_JSON,
    EPISODES_CSV,
    default_run_dir,
    prepare_run_dir,
    read_episode_log,
    trim_episode_log,
    write_json,
)
from maze_mujoco.trainer import Run, start_run, train_run
from maze_mujoco.video import write_episode_video


def check_outputs(cfg: TrainConfig) -> None:
    """Fail before any training time is spent if the final video could not be rendered."""
    if not cfg.video:
        return
    try:
        check_gl()
    except RuntimeError as err:
        raise ValueError(f"{err} (or pass --no-video)") from None


def new_run(cfg: TrainConfig) -> Run:
    """A fresh run of ``cfg`` in its folder (``cfg.out`` or a new one under ``runs/``).

    Everything that can be refused is checked first (the config, the layout, the env, GL for
    the video, the folder), so a bad input raises ``ValueError`` and leaves nothing behind.
    """
    validate_config(cfg)
    layout = load_layout(cfg.layout)  # a bad layout fails before any folder is made
    make_env(cfg.env, layout, cfg.max_episode_moves).close()
    check_outputs(cfg)
    run_dir = Path(cfg.out) if cfg.out else default_run_dir(cfg.seed)
    existed = run_dir.exists()
    prepare_run_dir(run_dir, cfg.overwrite)
    cfg = dataclasses.replace(cfg, out=str(run_dir))
    try:
        run = start_run(cfg, run_dir)
        write_json(run_dir / CONFIG_JSON, asdict(cfg))
    except BaseException:
        if not existed:  # leave nothing behind; rmdir only ever removes an empty folder
            with contextlib.suppress(OSError):
                (run_dir / CONFIG_JSON).unlink(missing_ok=True)
                run_dir.rmdir()
        raise
    return run


def resume_run(folder: str | Path, overrides: dict[str, Any] | None = None) -> Run:
    """Continue the run in ``folder`` from its checkpoint; ``overrides`` change its config."""
    run_dir = Path(folder)
    data = load_checkpoint(checkpoint_path(run_dir))
    saved = config_from_dict(data["config"])
    overrides = dict(overrides or {})
    cfg = dataclasses.replace(saved, **{**overrides, "out": str(run_dir), "resume": None})
    if cfg.preset != saved.preset:
        raise ValueError("--preset cannot change on --resume")
    check_outputs(cfg)
    run = start_run(cfg, run_dir if run_dir.is_dir() else run_dir.parent, data)
    assert run.run_dir is not None
    trim_episode_log(run.run_dir / EPISODES_CSV, run.state.episodes)
    return run


def write_episode_outputs(run: Run) -> list[Path]:
    """Write ``episode.mp4`` / ``episode.rrd`` of the final greedy episode; returns the files.

    The one place those outputs are written, gated by ``config.video`` and ``config.record``.
    Both drive the physical robot, also for runs trained on the ideal env: the point is to see
    it drive. ``training.rrd`` beside them holds the training curves from ``episodes.csv``.
    """
    assert run.run_dir is not None
    cfg, layout, run_dir = run.config, run.layout, run.run_dir
    policy = Policy(run.agent.policy, layout, cfg)
    files: list[Path] = []
    properties = {"config": asdict(cfg)}
    if cfg.video:
        video = write_episode_video(layout, policy.action, run_dir / "episode.mp4",
                                    seed=cfg.seed, max_moves=cfg.max_episode_moves,
                                    obs=cfg.obs)  # fmt: skip
        files.append(video.path)
    if cfg.record:
        stats = record_episodes(layout, policy, run_dir / "episode.rrd", seed=cfg.seed,
                                max_moves=cfg.max_episode_moves, properties=properties,
                                obs=cfg.obs)  # fmt: skip
        files.append(stats.path)
        episodes = read_episode_log(run_dir / EPISODES_CSV)
        files.append(record_training(run_dir / "training.rrd", episodes, properties=properties,
                                     layout=layout, q_function=policy, obs=cfg.obs))  # fmt: skip
    return files


def run_experiment(cfg: TrainConfig | dict[str, Any], out: str | Path | None = None) -> dict:
    """Train ``cfg`` (a config, or a preset name and fields as a dict) into the folder ``out``
    and write its outputs; returns the metrics, with ``outputs`` listing the files written."""
    if isinstance(cfg, dict):
        values = dict(cfg)
        cfg = preset_config(values.pop("preset", "default"), **values)
    if out is not None:
        cfg = dataclasses.replace(cfg, out=str(out))
    run = new_run(cfg)
    metrics = train_run(run)
    if metrics["stopped"] != "interrupted":
        metrics["outputs"] = [str(p) for p in write_episode_outputs(run)]
    return metrics
