"""What the agent sees of its cell: the grid envs' observation options, as data.

- ``xy``: the tutorial's normalised ``(row, col)`` in ``[0, 1]^2`` (float32, shape ``(2,)``),
  the envs' default so the tutorial and existing clients keep working. Two cells side by side
  are close inputs, so a network must draw sharp borders between them to act differently;
- ``onehot``: one entry per cell of the grid, 1 at the robot's cell (shape ``(rows * cols,)``,
  row-major): every cell its own input, the representation tabular Q-learning has, and the one
  the trainer's default preset uses;
- ``twohot``: a one-hot row and a one-hot column side by side (shape ``(rows + cols,)``).

:class:`CellObservation` is the one encoder: the envs return it, and the trainer, the evaluation
and the recorder ask it about cells the robot is not on (a policy over every free cell).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from gymnasium import spaces

from maze_mujoco.layout import Cell, Layout

OBSERVATIONS = ("xy", "onehot", "twohot")
"""The observation kinds of the grid envs; ``xy`` is their default."""


def check_observation(kind: str) -> str:
    """``kind`` if it names an observation, else ``ValueError`` listing the choices."""
    if kind not in OBSERVATIONS:
        raise ValueError(f"obs must be one of {', '.join(OBSERVATIONS)}, got {kind!r}")
    return kind


@dataclass(frozen=True)
class CellObservation:
    """The observation of kind ``kind`` of any cell of ``layout``."""

    layout: Layout
    kind: str = "xy"

    def __post_init__(self) -> None:
        check_observation(self.kind)

    @cached_property
    def space(self) -> spaces.Box:
        """The Gymnasium space of these observations (float32 in ``[0, 1]``)."""
        n_rows, n_cols = self.layout.shape
        size = {"xy": 2, "onehot": n_rows * n_cols, "twohot": n_rows + n_cols}[self.kind]
        return spaces.Box(0.0, 1.0, shape=(size,), dtype=np.float32)

    def __call__(self, cell: Cell) -> np.ndarray:
        """The observation of ``cell``."""
        if self.kind == "xy":
            return self.layout.normalise(cell)
        n_rows, n_cols = self.layout.shape
        obs = np.zeros(self.space.shape, dtype=np.float32)
        if self.kind == "onehot":
            obs[cell[0] * n_cols + cell[1]] = 1.0
        else:
            obs[cell[0]] = obs[n_rows + cell[1]] = 1.0
        return obs

    def cell(self, obs: np.ndarray) -> Cell:
        """The cell an observation shows (the inverse of calling this)."""
        if self.kind == "xy":
            return self.layout.denormalise(obs)
        n_rows, n_cols = self.layout.shape
        obs = np.asarray(obs)
        if self.kind == "onehot":
            return divmod(int(np.argmax(obs)), n_cols)
        return int(np.argmax(obs[:n_rows])), int(np.argmax(obs[n_rows:]))
