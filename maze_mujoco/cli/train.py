"""``python train.py`` / ``maze-mujoco train``: train, write the run folder, show the policy."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Any

from maze_mujoco.cli.args import config_parser, flat_fields
from maze_mujoco.config import TrainConfig, preset_config
from maze_mujoco.evaluation import summary
from maze_mujoco.experiment import new_run, resume_run, write_episode_outputs
from maze_mujoco.policy import Policy
from maze_mujoco.runs import METRICS_JSON, write_json
from maze_mujoco.trainer import Run, run_metrics, save_run, train_run
from maze_mujoco.vector import WorkerDied

_UNSET = object()


def explicit_flags(parser: argparse.ArgumentParser, argv: list[str] | None) -> dict[str, Any]:
    """The config fields given on the command line (not left at their defaults)."""
    parser.set_defaults(**dict.fromkeys(flat_fields(TrainConfig), _UNSET))
    ns = parser.parse_args(argv)
    return {k: v for k, v in vars(ns).items() if v is not _UNSET}


def setup_from_argv(argv: list[str] | None, prog: str | None) -> Run:
    """Parse the command line and build the run (fresh or resumed); ``ValueError`` on bad input."""
    flags = explicit_flags(config_parser(TrainConfig, prog), argv)
    if flags.get("resume"):
        return resume_run(flags.pop("resume"), flags)
    return new_run(preset_config(flags.get("preset", "default"), **flags))


@contextlib.contextmanager
def stop_signals() -> Iterator[list[int]]:
    """Treat SIGTERM like Ctrl-C while training: the trainer saves a checkpoint and stops.

    The first SIGINT or SIGTERM raises ``KeyboardInterrupt``; later ones are ignored so they
    cannot cut off the save that follows (a checkpoint is atomic, so ``kill -9`` stays safe).
    Yields the list of signals caught; the previous handlers are restored on exit.
    """
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught  # only the main thread may set handlers; leave the defaults
        return

    def handler(signum: int, frame: object) -> None:
        caught.append(signum)
        if len(caught) == 1:
            raise KeyboardInterrupt

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield caught
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def interrupted_exit_code(caught: list[int]) -> int:
    """The shell's code for death by the first signal caught: 130 (SIGINT), 143 (SIGTERM)."""
    return 128 + (caught[0] if caught else signal.SIGINT)


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """Train, write the run folder, print the summary; 2 on bad input, 130/143 on a signal."""
    prog = prog or "train.py"
    try:
        run = setup_from_argv(argv, prog)
    except ValueError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    assert run.run_dir is not None
    cfg = run.config
    what = "resuming" if run.resumed else "training"
    print(
        f"{what} on the {cfg.env} {run.layout.name!r} maze (optimal path "
        f"{run.layout.optimal_moves} moves), preset {cfg.preset}, seed {cfg.seed} -> {run.run_dir}"
    )
    with stop_signals() as caught:
        try:
            metrics = train_run(run)
        except KeyboardInterrupt:  # after the loop: in its last save or the final evaluation
            save_run(run)
            write_json(run.run_dir / METRICS_JSON, run_metrics(run))
            metrics = {"stopped": "interrupted"}
        except WorkerDied as err:  # train_run saved the run on its way out
            print(f"{prog}: error: {err}; continue with --resume {run.run_dir}", file=sys.stderr)
            return 1
        if metrics["stopped"] == "interrupted":
            print(f"interrupted: checkpoint saved; continue with --resume {run.run_dir}")
            return interrupted_exit_code(caught)
        policy = Policy(run.agent.policy, run.layout, cfg)
        print(summary(metrics, run.layout, policy.arrows()))
        try:
            for path in write_episode_outputs(run):
                print(f"wrote {path}")
        except KeyboardInterrupt:
            print(f"interrupted while writing the final outputs; the run in {run.run_dir} is saved")
            return interrupted_exit_code(caught)
    return 0
