"""``maze-mujoco record [CHECKPOINT] -o rollout.rrd``: record episodes to a Rerun file."""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass

from maze_mujoco.cli.args import check_output_file, config_from_args, config_parser
from maze_mujoco.layout import MAX_EPISODE_MOVES, load_layout
from maze_mujoco.policy import WeightsChoice, load_policy
from maze_mujoco.recording import CAMERA_FPS, record_episodes


@dataclass
class RecordConfig(WeightsChoice):
    """Record episodes of a checkpoint's policy (or random moves without one) to a Rerun file.

    Open the file with `rerun FILE`.
    """

    episodes: int = 1
    """Episodes to record, one after another on one timeline."""
    seed: int = 0
    """Seed of the env's start noise and of the exploration."""
    epsilon: float = 0.0
    """Chance of a random move instead of the greedy one (ignored without a checkpoint)."""
    layout: str | None = None
    """Maze without a checkpoint (default seed); with one it must match the checkpoint's."""
    camera: bool = False
    """Add JPEG frames of the top camera (slow: renders the scene)."""
    camera_fps: float = CAMERA_FPS
    """Camera frames per second of sim time."""
    max_moves: int = MAX_EPISODE_MOVES
    """Moves before an episode stops."""


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """Record; one ``PROG: error:`` line and status 2 on bad input."""
    parser = config_parser(RecordConfig, prog)
    parser.add_argument(
        "checkpoint",
        nargs="?",
        default=None,
        help="a checkpoint.pt or a run folder holding one (default: random moves)",
    )
    parser.add_argument(
        "-o",
        "--output",
        default="rollout.rrd",
        help="the .rrd file to write (default: rollout.rrd)",
    )
    ns = parser.parse_args(argv)
    cfg = config_from_args(RecordConfig, ns)
    prog = parser.prog
    try:
        check_output_file(ns.output)
        q_function, properties, obs = None, {}, "xy"
        layout = load_layout(cfg.layout or "seed")
        if ns.checkpoint is not None:
            policy = load_policy(ns.checkpoint, cfg.weights)
            if cfg.layout is not None and layout.grid != policy.layout.grid:
                raise ValueError(
                    f"--layout {cfg.layout!r} is not the layout the checkpoint was "
                    f"trained on ({policy.layout.name!r})"
                )
            layout, q_function, obs = policy.layout, policy, policy.config.obs
            properties = {
                "config": dataclasses.asdict(policy.config),
                "checkpoint": {"path": policy.source},
            }
        stats = record_episodes(
            layout,
            q_function,
            ns.output,
            episodes=cfg.episodes,
            seed=cfg.seed,
            epsilon=cfg.epsilon if q_function is not None else 1.0,
            camera_frames=cfg.camera,
            camera_fps=cfg.camera_fps,
            max_moves=cfg.max_moves,
            properties=properties,
            obs=obs,
        )
    except (ValueError, OSError) as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    episodes = ", ".join(
        f"{o} in {m} moves (return {r:+.1f})"
        for o, m, r in zip(stats.outcomes, stats.moves, stats.returns, strict=True)
    )
    print(f"wrote {stats.path}: {episodes}; open it with `rerun {stats.path}`")
    return 0
