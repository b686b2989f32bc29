"""``python -m maze_mujoco.cli``: the same as the ``maze-mujoco`` command."""

import sys

from maze_mujoco.cli import main

sys.exit(main())
