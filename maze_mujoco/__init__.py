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

from maze_mujoco.envs import ENV_IDS, make_env, register_envs  # noqa: E402
from maze_mujoco.layout import (  # noqa: E402
    LAYOUTS,
    MAX_EPISODE_MOVES,
    Layout,
    load_layout,
    parse_layout,
)

__version__ = "0.2.0"

MAX_MOVES = MAX_EPISODE_MOVES
"""Default time limit of the grid envs, in moves (the name this package has always exported)."""

register_envs()

__all__ = [
    "ENV_IDS",
    "LAYOUTS",
    "MAX_EPISODE_MOVES",
    "MAX_MOVES",
    "Layout",
    "__version__",
    "load_layout",
    "make_env",
    "parse_layout",
]
