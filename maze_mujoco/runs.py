"""Run folders and their files: the folder itself, ``episodes.csv`` (one schema), JSON files.

A run folder holds ``config.json``, ``checkpoint.pt``, ``episodes.csv`` (one row per episode,
line-buffered so a kill loses none), ``metrics.json`` and the episode outputs. This module
is the only one that knows the ``episodes.csv`` schema: the trainer writes rows with
:class:`EpisodeLog`, and the recorder and the soak read them with :func:`read_episode_log` /
:func:`parse_episode_row`.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Mapping
from datetime import datetime
from pathlib import Path
from typing import Any

from maze_mujoco.atomic import atomic_write_text

EPISODES_CSV, METRICS_JSON, CONFIG_JSON = "episodes.csv", "metrics.json", "config.json"

EPISODE_FIELDS = (
    "episode", "moves", "length", "return", "outcome", "epsilon", "loss", "status", "wall_seconds",
)  # fmt: skip
"""The columns of ``episodes.csv``: the episode's number (from 1), the training moves so far,
the episode's moves, its return, how it ended (:data:`maze_mujoco.rollout.OUTCOMES`), the
exploration rate and last loss, the progress word, and the wall seconds since training began."""


def default_run_dir(seed: int, root: Path = Path("runs")) -> Path:
    """A new folder name, never an existing one: ``runs/<date>-<time>-seed<seed>[-n]``."""
    base = root / f"{datetime.now():%Y%m%d-%H%M%S}-seed{seed}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def prepare_run_dir(path: Path, overwrite: bool) -> Path:
    """Create the run folder (a non-empty one only if ``overwrite``) and check it is writable."""
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {path} exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise ValueError(
            f"run folder {path} already exists and is not empty; "
            "use --overwrite to replace it or --resume to continue it"
        )
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-test"
        probe.write_text("", encoding="utf-8")
        probe.unlink()
    except OSError as err:
        raise ValueError(f"cannot write the run folder {path}: {err.strerror or err}") from None
    return path


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as indented JSON, atomically (temp file, fsync, rename)."""
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


class EpisodeLog:
    """Appends rows of :data:`EPISODE_FIELDS` to ``episodes.csv``, each on disk at once."""

    def __init__(self, path: Path, append: bool):
        """Start a new log at ``path`` (header first), or ``append`` to an existing one."""
        new = not (append and path.exists())
        # Line-buffered: each episode's row is on disk before the next, so a kill loses none.
        self.file = open(path, "w" if new else "a", newline="", encoding="utf-8", buffering=1)  # noqa: SIM115
        self.writer = csv.writer(self.file)
        if new:
            self.writer.writerow(EPISODE_FIELDS)

    def write(self, **row: Any) -> None:
        """One episode's row; every field of :data:`EPISODE_FIELDS` must be given."""
        self.writer.writerow([row[name] for name in EPISODE_FIELDS])

    def close(self) -> None:
        """Close the file."""
        self.file.close()


def parse_episode_row(raw: Mapping[str, str]) -> dict[str, Any]:
    """One row of ``episodes.csv`` (text per column) with numbers as numbers."""
    row: dict[str, Any] = {}
    for key, text in raw.items():
        try:
            row[key] = int(text)
        except ValueError:
            try:
                row[key] = float(text)
            except ValueError:
                row[key] = text
    return row


def read_episode_log(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of a trainer's ``episodes.csv``, numbers as numbers."""
    with open(path, newline="", encoding="utf-8") as f:
        return [parse_episode_row(raw) for raw in csv.DictReader(f)]


def trim_episode_log(path: Path, episodes: int) -> None:
    """Cut ``episodes.csv`` back to the header and rows ``1..episodes`` of a resumed checkpoint.

    After a crash the log may run ahead of the last checkpoint (or end in a half row); resuming
    replays those episodes, so their rows go, and the log again has one row per episode.
    """
    if not path.is_file():
        return

    def number(line: str) -> int:  # a half row (no line end) counts as past the checkpoint
        head = line.split(",", 1)[0]
        return int(head) if line.endswith("\n") and head.isdigit() else episodes + 1

    with open(path, encoding="utf-8", newline="") as f:
        lines = f.read().splitlines(keepends=True)
    keep = lines[:1] + [line for line in lines[1:] if number(line) <= episodes]
    if keep != lines:
        atomic_write_text(path, "".join(keep))
