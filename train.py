"""Train the DQN on a treasure maze: ``python train.py --help``."""

from maze_mujoco.cli import train_script

raise SystemExit(train_script())
