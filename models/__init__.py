"""MJCF models shipped with maze-mujoco (installed as ``maze_mujoco.models``)."""
