"""Checkpoints that lose nothing: written atomically, read with ``weights_only=True``, checked.

A checkpoint is one ``torch.save`` of plain containers and tensors: the agent's networks,
optimiser, replay buffer, counters and RNG state, the trainer's counters, the config, the
layout it was trained on and its network's spec (kind and shapes, see
:mod:`maze_mujoco.networks`). Anything that is not such a file, or that was trained on another
layout or network, raises :class:`CheckpointError` with a message for a person.

Version 1 checkpoints (maze-mujoco 0.1, before networks had a kind) still load as policies,
to evaluate, render and record: their network is the tutorial's MLP, with the same weights'
names. They cannot be resumed: their optimiser state is of a kind this version no longer has.

Every run file that must survive a crash (``checkpoint.pt``, ``metrics.json``, ``config.json``)
goes through :func:`maze_mujoco.atomic.atomic_write`: a ``kill -9`` at any moment leaves either
the old file or the new one under the name, never a part of one; a leftover ``*.tmp`` is never
read and is replaced by the next save.
"""

from __future__ import annotations

import os
import pickle
import re
import warnings
import zipfile
from pathlib import Path
from typing import Any

import torch

from maze_mujoco import atomic

CHECKPOINT_NAME = "checkpoint.pt"
BEST_NAME = "best.pt"
"""The weights of a run's best evaluation so far (a checkpoint that holds only the policy)."""
FORMAT = "maze-mujoco-dqn"
VERSION = 2
READABLE_VERSIONS = (1, 2)
"""Versions whose policy loads; only :data:`VERSION` resumes."""
REQUIRED_KEYS = ("format", "version", "config", "layout", "network", "agent", "trainer")


class CheckpointError(ValueError):
    """A checkpoint that is missing, damaged, or does not fit the run asking for it."""


def checkpoint_path(path: str | os.PathLike) -> Path:
    """The checkpoint file for ``path``: the file itself, or ``checkpoint.pt`` inside a folder."""
    p = Path(path)
    return p / CHECKPOINT_NAME if p.is_dir() else p


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` as a checkpoint to ``path`` atomically (:mod:`maze_mujoco.atomic`)."""
    full = {"format": FORMAT, "version": VERSION, **payload}
    return atomic.atomic_write(path, lambda f: torch.save(full, f))


def _refusal(file: Path, err: Exception) -> str:
    """One line for a file ``torch.load`` would not read, naming why."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    blocked = re.search(r"GLOBAL (\S+)", str(err))
    if isinstance(err, pickle.UnpicklingError) and blocked is not None:
        return (
            f"{file} was refused, not loaded: unpickling it would call {blocked[1]}; "
            "a checkpoint holds only tensors and plain containers"
        )
    first = lines[0].split(". ")[0] if lines else type(err).__name__
    return f"{file} is damaged or not a maze-mujoco checkpoint: {first[:160]}"


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a checkpoint file (or a run folder holding ``checkpoint.pt``)."""
    file = checkpoint_path(path)
    if not file.is_file():
        stopped_early = file.parent.is_dir() and (file.parent / "config.json").is_file()
        why = " (the run stopped before its first checkpoint was saved)" if stopped_early else ""
        raise CheckpointError(f"no checkpoint at {file}{why}")
    # torch.save writes a zip archive. Anything else (a plain pickle, a file cut off before
    # its zip directory) is refused here, so no unpickler ever sees it.
    with open(file, "rb") as f:
        head = f.read(2)
    if not zipfile.is_zipfile(file):
        if head[:1] == b"\x80":
            raise CheckpointError(f"{file} is a plain pickle, not a checkpoint; it was not loaded")
        raise CheckpointError(
            f"{file} is not a complete checkpoint (empty, cut off or another format)"
        )
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols on foreign files
            warnings.simplefilter("ignore")
            data = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as err:  # a damaged or foreign file can fail in many ways inside torch
        raise CheckpointError(_refusal(file, err)) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{file} is not a maze-mujoco DQN checkpoint")
    if data.get("version") not in READABLE_VERSIONS:
        raise CheckpointError(
            f"{file} has checkpoint version {data.get('version')}, this code reads "
            f"{', '.join(map(str, READABLE_VERSIONS))}"
        )
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise CheckpointError(f"{file} is incomplete: missing {', '.join(missing)}")
    wrong = [k for k in REQUIRED_KEYS[2:] if not isinstance(data[k], dict)]
    grid = data["layout"].get("grid") if "layout" not in wrong else None
    if not (isinstance(grid, list | tuple) and grid and all(isinstance(r, str) for r in grid)):
        wrong = wrong or ["layout"]
    if wrong:
        raise CheckpointError(f"{file} is damaged: malformed {', '.join(wrong)}")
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


def network_spec_of(data: dict[str, Any]) -> dict[str, Any]:
    """The network spec a checkpoint records (a version 1 one is the tutorial's MLP)."""
    net = data["network"]
    if data.get("version") == 1:
        return {
            "kind": "mlp",
            "obs_shape": [int(net.get("obs_dim", 2))],
            "n_actions": int(net.get("n_actions", 4)),
            "hidden_size": int(net.get("hidden_size", 128)),
        }
    return dict(net)


def check_resumable(data: dict[str, Any], source: str = "checkpoint") -> None:
    """Raise :class:`CheckpointError` unless training can continue from ``data``."""
    if "optimizer" not in data["agent"]:  # best.pt
        raise CheckpointError(
            f"{source} holds only a policy (the best weights); resume from {CHECKPOINT_NAME}"
        )
    if data.get("version") != VERSION:
        raise CheckpointError(
            f"{source} has checkpoint version {data.get('version')} (an older maze-mujoco): its "
            "policy can be evaluated, rendered and recorded, but training cannot resume from it"
        )


def check_network(data: dict[str, Any], spec: dict[str, Any], source: str = "checkpoint") -> None:
    """Raise :class:`CheckpointError` unless the checkpoint's network is ``spec``."""
    got = network_spec_of(data)
    if got != spec:
        raise CheckpointError(f"{source}: its network shape {got} does not match this run's {spec}")
