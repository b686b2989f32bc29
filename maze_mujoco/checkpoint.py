"""Checkpoints that lose nothing: written atomically, read with ``weights_only=True``, checked.

A checkpoint is one ``torch.save`` of plain containers and tensors: the agent's networks,
optimiser, replay buffer, counters and RNG state, the trainer's counters, the config and the
layout it was trained on. Anything that is not such a file, or that was trained on another
layout or network shape, raises :class:`CheckpointError` with a message for a person.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

CHECKPOINT_NAME = "checkpoint.pt"
FORMAT = "maze-mujoco-dqn"
VERSION = 1
REQUIRED_KEYS = ("format", "version", "config", "layout", "network", "agent", "trainer")


class CheckpointError(ValueError):
    """A checkpoint that is missing, damaged, or does not fit the run asking for it."""


def checkpoint_path(path: str | os.PathLike) -> Path:
    """The checkpoint file for ``path``: the file itself, or ``checkpoint.pt`` inside a folder."""
    p = Path(path)
    return p / CHECKPOINT_NAME if p.is_dir() else p


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically: a temporary file, flushed, then renamed."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    full = {"format": FORMAT, "version": VERSION, **payload}
    with open(tmp, "wb") as f:
        torch.save(full, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a checkpoint file (or a run folder holding ``checkpoint.pt``)."""
    file = checkpoint_path(path)
    if not file.is_file():
        raise CheckpointError(f"no checkpoint at {file}")
    try:
        data = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as err:  # a damaged or foreign file can fail in many ways inside torch
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"{file} is not a readable maze-mujoco checkpoint (damaged or another format): "
            f"{first[:200]}"
        ) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{file} is not a maze-mujoco DQN checkpoint")
    if data.get("version") != VERSION:
        raise CheckpointError(
            f"{file} has checkpoint version {data.get('version')}, this code reads {VERSION}"
        )
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise CheckpointError(f"{file} is incomplete: missing {', '.join(missing)}")
    return data


def check_layout(data: dict[str, Any], grid: tuple[str, ...], source: str = "checkpoint") -> None:
    """Raise :class:`CheckpointError` unless the checkpoint was trained on the layout ``grid``."""
    trained = tuple(data["layout"]["grid"])
    if trained != tuple(grid):
        name = data["layout"].get("name", "?")
        raise CheckpointError(
            f"{source} was trained on another layout ({name!r}, "
            f"{len(trained)}x{len(trained[0])}); it cannot drive this maze"
        )


def check_network(data: dict[str, Any], obs_dim: int, n_actions: int, hidden_size: int) -> None:
    """Raise :class:`CheckpointError` unless the checkpoint's network has this shape."""
    net = data["network"]
    want = {"obs_dim": obs_dim, "n_actions": n_actions, "hidden_size": hidden_size}
    got = {k: net.get(k) for k in want}
    if got != want:
        raise CheckpointError(f"checkpoint network shape {got} does not match the expected {want}")
