"""Train the DQN on a treasure maze: ``python train.py --help``."""

from maze_mujoco.cli.train import main

raise SystemExit(main())
