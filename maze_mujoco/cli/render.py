"""``maze-mujoco render [CHECKPOINT] -o episode.mp4``: write episodes as a video."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

from maze_mujoco.cli.args import check_output_file, config_from_args, config_parser
from maze_mujoco.gl import check_gl
from maze_mujoco.layout import MAX_EPISODE_MOVES, load_layout
from maze_mujoco.policy import WeightsChoice, load_policy
from maze_mujoco.scene import CAMERAS
from maze_mujoco.video import DEFAULT_FPS, DEFAULT_HEIGHT, DEFAULT_WIDTH, write_episode_video


@dataclass
class RenderConfig(WeightsChoice):
    """Render episodes of a checkpoint's greedy policy (or of random moves) to an mp4 video."""

    camera: str = field(default="top", metadata={"choices": CAMERAS})
    """Camera: top (the whole maze from above) or follow (behind the robot)."""
    episodes: int = 1
    """Episodes to render, one after the other in the same video."""
    width: int = DEFAULT_WIDTH
    """Frame width in pixels (even)."""
    height: int = DEFAULT_HEIGHT
    """Frame height in pixels (even)."""
    fps: int = DEFAULT_FPS
    """Frames per second of sim time; must divide the controller's 50 Hz (25 or 50)."""
    seed: int = 0
    """Seed of the first reset and of the random policy."""
    max_moves: int | None = None
    """Moves before an episode is cut off (default: the checkpoint's episode limit, or 100)."""
    layout: str | None = None
    """Maze for the random policy: a layout name, text map or file (default: seed). A
    checkpoint drives the maze it was trained on."""
    caption: bool = True
    """Draw the move, action, reward and return on the frames."""


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """Render; one ``PROG: error:`` line and status 2 on bad input."""
    prog = prog or "maze-mujoco render"
    parser = config_parser(RenderConfig, prog)
    parser.add_argument(
        "checkpoint", nargs="?", default=None,
        help="a checkpoint.pt file or a run folder holding one (default: random moves)",
    )  # fmt: skip
    parser.add_argument(
        "-o", "--output", default="episode.mp4", help="the mp4 file to write (default: episode.mp4)"
    )
    ns = parser.parse_args(argv)
    cfg = config_from_args(RenderConfig, ns)
    try:
        check_output_file(ns.output)
        check_gl()
        actor = None
        max_moves = MAX_EPISODE_MOVES if cfg.max_moves is None else cfg.max_moves
        if ns.checkpoint is not None:
            if cfg.layout is not None:
                raise ValueError("--layout is for random moves; a checkpoint drives its own maze")
            trained = load_policy(ns.checkpoint, cfg.weights)
            layout, actor = trained.layout, trained.action
            if cfg.max_moves is None:
                max_moves = trained.config.max_episode_moves
        else:
            layout = load_layout(cfg.layout or "seed")
        obs = trained.config.obs if ns.checkpoint is not None else "xy"
        stats = write_episode_video(
            layout, actor, ns.output, camera=cfg.camera, width=cfg.width, height=cfg.height,
            fps=cfg.fps, seed=cfg.seed, max_moves=max_moves, episodes=cfg.episodes,
            caption=cfg.caption, obs=obs,
        )  # fmt: skip
    except (ValueError, RuntimeError, OSError) as err:
        print(f"{prog}: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    who = "random moves" if actor is None else f"checkpoint {trained.source}"
    print(
        f"wrote {stats.path}: {stats.frames} frames, {stats.width}x{stats.height} at {stats.fps} "
        f"fps, {stats.sim_seconds:.2f} s of sim time, {who} on {layout.name!r} "
        f"({stats.wall_seconds:.1f} s to render)"
    )
    for i, ep in enumerate(stats.episodes, 1):
        print(
            f"  episode {i}: {ep.outcome} after {ep.moves} moves, "
            f"return {ep.episode_return:+.1f}, {ep.sim_seconds:.2f} s"
        )
    return 0
