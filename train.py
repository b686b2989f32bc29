"""Train the DQN on a treasure maze: ``python train.py --help``."""

from maze_mujoco.train import main

raise SystemExit(main())
