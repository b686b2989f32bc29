"""maze-mujoco: a wheeled robot in MuJoCo learns with Deep Q-Learning to cross a treasure maze.

Importing the package registers three Gymnasium envs:

- ``maze_mujoco/TreasureMaze-v0``: continuous wheel-velocity control on the physical maze.
- ``maze_mujoco/TreasureMazeGrid-v0``: the same physics behind four discrete moves.
- ``maze_mujoco/TreasureMazeIdeal-v0``: the four-move grid world with no physics.
"""

import os

# MuJoCo picks its GL backend when it is first imported: without a display, use EGL (headless).
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

from gymnasium.envs.registration import register  # noqa: E402

from maze_mujoco.layout import LAYOUTS  # noqa: E402, Layout, load_layout, parse_layout

__version__ = "0.1.0"

MAX_MOVES = 100
"""Default time limit of the grid envs, in moves."""

register(
    id="maze_mujoco/TreasureMaze-v0",
    entry_point="maze_mujoco.env:TreasureMazeEnv",
    max_episode_steps=2000,
)
register(
    id="maze_mujoco/TreasureMazeGrid-v0",
    entry_point="maze_mujoco.grid:make_grid_env",
    max_episode_steps=MAX_MOVES,
)
register(
    id="maze_mujoco/TreasureMazeIdeal-v0",
    entry_point="maze_mujoco.ideal:IdealMazeEnv",
    max_episode_steps=MAX_MOVES,
)

__all__ = ["LAYOUTS", "Layout", "MAX_MOVES", "load_layout", "parse_layout", "__version__"]
