"""``TreasureMazeIdeal-v0``: the tutorial's grid world done right, with no physics.

The reference the physical grid env is checked against, and a fast env for debugging agents:
the same spaces, rewards and endings as ``TreasureMazeGrid-v0``.
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium import spaces

from maze_mujoco.layout import (
    ACTION_NAMES,
    Layout,
    check_action,
    load_layout,
    picture,
    reward_terms,
    start_cell,
    text_map,
)
from maze_mujoco.observations import CellObservation


class IdealMazeEnv(gym.Env):
    """Four moves on the grid: 0 up, 1 right, 2 down, 3 left; blocked moves stay in place.

    Observation: the normalised ``(row, col)``, or with ``obs=`` another kind of
    :mod:`maze_mujoco.observations`. Reward: +10 treasure, -10 trap (both end the episode), -0.1
    otherwise. ``reset(options={"start_cell": (r, c)})`` starts on any free cell.
    """

    metadata = {"render_modes": ["rgb_array", "ansi"], "render_fps": 4}

    def __init__(
        self, layout: str | Layout = "seed", render_mode: str | None = None, obs: str = "xy"
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.layout = load_layout(layout)
        self.render_mode = render_mode
        self.observe = CellObservation(self.layout, obs)
        """The observation of any cell (see :mod:`maze_mujoco.observations`)."""
        self.observation_space = self.observe.space
        self.action_space = spaces.Discrete(4)
        self.cell = self.layout.start

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.cell = start_cell(self.layout, options)
        return self.observe(self.cell), {"cell": self.cell}

    def step(self, action):
        action = check_action(action)
        self.cell = self.layout.move(self.cell, action)
        terms = reward_terms(self.layout, self.cell)
        terminated = self.layout.is_terminal(self.cell)
        info = {"cell": self.cell, "action_name": ACTION_NAMES[action], **terms}
        return self.observe(self.cell), sum(terms.values()), terminated, False, info

    def render(self):
        if self.render_mode == "rgb_array":
            return picture(self.layout, robot=self.cell)
        if self.render_mode == "ansi":
            return text_map(self.layout, robot=self.cell)
        return None
