"""A trained Q-network as a policy: the greedy action table, and loading one from a checkpoint.

:func:`q_table` and :func:`greedy_actions` are the one place where a Q-function is asked about
every free cell of a maze at once (one batched forward pass): the trainer's solved check, the
evaluation, the terminal map's arrows and the Rerun policy map all use them.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from maze_mujoco.checkpoint import (
    BEST_NAME,
    CHECKPOINT_NAME,
    CheckpointError,
    load_checkpoint,
    network_spec_of,
)
from maze_mujoco.config import TrainConfig, config_from_dict
from maze_mujoco.layout import Cell, Layout, load_layout
from maze_mujoco.networks import QNetwork, build_network
from maze_mujoco.observations import CellObservation
from maze_mujoco.rollout import QFunction

Encoder = Callable[[Cell], np.ndarray]
"""A cell -> the observation an agent sees there."""

WEIGHTS = ("best", "last")
"""Which weights of a run folder a policy loads: the best evaluation's (``best.pt``, where the
run has one) or the last state's (``checkpoint.pt``)."""


@dataclass
class WeightsChoice:
    """Which weights of a run folder to load."""

    weights: str = field(default="best", metadata={"choices": WEIGHTS})
    """Which weights of a run folder: best (best.pt, the best evaluation during training, where
    the run has one) or last (checkpoint.pt, the final state)."""


def q_table(q_fn: QFunction, layout: Layout, encode: Encoder) -> dict[Cell, np.ndarray]:
    """Q-values of every free cell of ``layout``, from one batched forward pass; ``encode``
    gives the observation of a cell (a :class:`~maze_mujoco.observations.CellObservation`)."""
    cells = layout.free_cells
    q = np.asarray(q_fn(np.stack([encode(c) for c in cells])), dtype=np.float64)
    return dict(zip(cells, q, strict=True))


def greedy_actions(q_fn: QFunction, layout: Layout, encode: Encoder) -> dict[Cell, int]:
    """The greedy action on every free cell (ties go to the first action, as ``argmax``)."""
    return {cell: int(np.argmax(q)) for cell, q in q_table(q_fn, layout, encode).items()}


@dataclass
class Policy:
    """A trained Q-network as a function: observation(s) -> Q-values, with what it knows."""

    network: QNetwork
    layout: Layout
    """The maze it was trained on."""
    config: TrainConfig
    """How it was trained."""
    source: str = ""
    """The file it was loaded from, if any."""

    @cached_property
    def observe(self) -> CellObservation:
        """The observation of any cell, as the policy was trained to see it."""
        return CellObservation(self.layout, self.config.obs)

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.network(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy()

    def action(self, obs: np.ndarray) -> int:
        """The greedy action for ``obs``."""
        return int(np.argmax(self(obs)))

    def arrows(self) -> dict[Cell, int]:
        """The greedy action on every free cell, for :func:`~maze_mujoco.layout.text_map`."""
        return greedy_actions(self, self.layout, self.observe)


def load_error(err: Exception) -> str:
    """One line for a state dict that does not fit its network: torch's first complaint."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    detail = next((line for line in lines if "size mismatch" in line), lines[-1] if lines else "")
    return f"the network shape does not match the saved weights ({detail[:240]})"


def policy_file(path: str | os.PathLike, weights: str = "best") -> Path:
    """The file a policy loads from ``path``: the file itself, or in a run folder ``best.pt``
    (for ``weights="best"``, where there is one) or ``checkpoint.pt``."""
    if weights not in WEIGHTS:
        raise ValueError(f"weights must be one of {', '.join(WEIGHTS)}, got {weights!r}")
    p = Path(path)
    if not p.is_dir():
        return p
    best = p / BEST_NAME
    return best if weights == "best" and best.is_file() else p / CHECKPOINT_NAME


def load_policy(checkpoint: str | os.PathLike, weights: str = "best") -> Policy:
    """The greedy policy of a checkpoint file or run folder (see :func:`policy_file`), with its
    layout and config."""
    file = policy_file(checkpoint, weights)
    data = load_checkpoint(file)
    cfg = config_from_dict(data["config"])
    layout = load_layout("\n".join(data["layout"]["grid"]))
    layout = dataclasses.replace(layout, name=data["layout"].get("name", layout.name))
    try:
        network = build_network(network_spec_of(data))
        agent = data["agent"]  # best.pt: its policy; checkpoint.pt: the average, or online
        network.load_state_dict(agent.get("policy") or agent.get("average") or agent["online"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"{file}: {load_error(err)}") from None
    network.eval()
    return Policy(network=network, layout=layout, config=cfg, source=str(file))
