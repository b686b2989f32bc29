"""The package's Gymnasium envs by name: their registrations and :func:`make_env`.

Envs are known here only by entry-point strings, as in Gymnasium's own registry, so nothing
here imports the physics until an env is made.
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium.envs.registration import register

from maze_mujoco.layout import MAX_EPISODE_MOVES, Layout
from maze_mujoco.observations import check_observation

CONTINUOUS_ID = "maze_mujoco/TreasureMaze-v0"
CONTINUOUS_MAX_STEPS = 2000
"""Time limit of the continuous env in 20 ms steps (40 s of sim time)."""

ENV_IDS = {
    "physical": "maze_mujoco/TreasureMazeGrid-v0",
    "ideal": "maze_mujoco/TreasureMazeIdeal-v0",
}
"""The four-move envs by the name the trainer and commands use (``--env``)."""


def register_envs() -> None:
    """Register the three envs with Gymnasium (idempotent)."""
    entries = (
        (CONTINUOUS_ID, "maze_mujoco.env:TreasureMazeEnv", CONTINUOUS_MAX_STEPS),
        (ENV_IDS["physical"], "maze_mujoco.grid:make_grid_env", MAX_EPISODE_MOVES),
        (ENV_IDS["ideal"], "maze_mujoco.ideal:IdealMazeEnv", MAX_EPISODE_MOVES),
    )
    for env_id, entry_point, limit in entries:
        if env_id not in gym.registry:
            register(id=env_id, entry_point=entry_point, max_episode_steps=limit)


def make_env(
    kind: str, layout: Layout, max_episode_moves: int = MAX_EPISODE_MOVES, obs: str = "xy"
) -> gym.Env:
    """A four-move env of ``kind`` (physical or ideal) on ``layout`` that shows ``obs`` (see
    :mod:`maze_mujoco.observations`); ``ValueError`` if either is unknown."""
    if kind not in ENV_IDS:
        raise ValueError(f"env must be one of {', '.join(ENV_IDS)}, got {kind!r}")
    check_observation(obs)
    register_envs()
    try:
        return gym.make(ENV_IDS[kind], layout=layout, max_episode_steps=max_episode_moves, obs=obs)
    except ModuleNotFoundError as err:
        raise ValueError(f"the {kind} env is not available ({err}); try --env ideal") from None
