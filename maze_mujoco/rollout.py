"""The one episode loop: an actor picks moves, listeners watch, one set of outcome labels.

Training evaluation, videos and Rerun recordings all run :func:`run_episode`; what differs is
the :class:`Listener` (frames for a video, rows for a recording, nothing for an evaluation),
as in Stable-Baselines3's ``evaluate_policy`` with its callback. The trainer's env workers
step with :func:`step_env`, the loop's own step, so every episode everywhere ends with one of
:data:`OUTCOMES`:

- ``treasure`` and ``trap``: the episode terminated in that cell;
- ``timeout``: the move limit ran out (a truncation the agent bootstraps through);
- a fault name from :data:`~maze_mujoco.env.FAULTS` (``tipped_over``, ``stuck``,
  ``diverged``, ...): the physics cut the episode short;
- ``stopped``: the caller stopped mid-episode (the trainer at the end of its budget).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from maze_mujoco.env import FAULTS
from maze_mujoco.layout import Cell, Layout

TREASURE, TRAP, TIMEOUT, STOPPED = "treasure", "trap", "timeout", "stopped"
OUTCOMES = (TREASURE, TRAP, TIMEOUT, STOPPED, *FAULTS)
"""Every label an episode can end with."""

QFunction = Callable[[np.ndarray], np.ndarray]
"""Observations, one ``(*obs_shape)`` or a batch ``(n, *obs_shape)``, to Q-values, ``(4,)`` or
``(n, 4)``."""


@dataclass(frozen=True)
class Decision:
    """What an actor chose: the move, and for the record its Q-values and how it was picked."""

    action: int
    q: np.ndarray | None = None
    """Q-values of the four moves, or None for an actor without a Q-function."""
    epsilon: float = 0.0
    """The exploration rate the move was drawn under."""
    explored: bool = False
    """True if the move was random, not greedy."""


Actor = Callable[[np.ndarray], "Decision | int"]
"""An observation -> a :class:`Decision`, or just the move (an int in ``0..3``)."""


def greedy(q_fn: QFunction) -> Actor:
    """The actor that always takes the move of highest Q."""

    def act(obs: np.ndarray) -> Decision:
        q = np.asarray(q_fn(obs), dtype=np.float64)
        return Decision(int(np.argmax(q)), q)

    return act


def epsilon_greedy(q_fn: QFunction | None, epsilon: float, rng: np.random.Generator) -> Actor:
    """Greedy on ``q_fn`` except with chance ``epsilon`` a random move from ``rng``; without a
    Q-function, always random."""

    def act(obs: np.ndarray) -> Decision:
        q = None if q_fn is None else np.asarray(q_fn(obs), dtype=np.float64)
        if q is None or rng.random() < epsilon:
            return Decision(int(rng.integers(4)), q, 1.0 if q is None else epsilon, True)
        return Decision(int(np.argmax(q)), q, epsilon)

    return act


def outcome_of(
    layout: Layout, cell: Cell, terminated: bool, truncated: bool, info: dict[str, Any]
) -> str | None:
    """How a step ended its episode (one of :data:`OUTCOMES`), or None if it goes on."""
    if terminated:
        return TREASURE if cell == layout.treasure else TRAP
    if truncated:
        return info.get("fault") or TIMEOUT
    return None


@dataclass
class Step:
    """One move: the observation it was picked from, what it did, and how the episode stands."""

    obs: np.ndarray | None
    """The observation the move was picked from (None where the caller keeps it)."""
    action: int
    reward: float
    next_obs: np.ndarray
    terminated: bool
    truncated: bool
    cell: Cell
    """The cell the move ended on."""
    info: dict[str, Any]
    outcome: str | None = None
    """How the episode ended with this move (see :data:`OUTCOMES`), None if it goes on."""


def step_env(env: gym.Env, obs: np.ndarray | None, action: int) -> Step:
    """Take move ``action`` (picked from ``obs``, which the step only carries) on ``env``."""
    next_obs, reward, terminated, truncated, info = env.step(action)
    cell = (int(info["cell"][0]), int(info["cell"][1]))
    layout = env.unwrapped.layout
    outcome = outcome_of(layout, cell, bool(terminated), bool(truncated), info)
    return Step(obs, int(action), float(reward), next_obs, bool(terminated), bool(truncated),
                cell, info, outcome)  # fmt: skip


@dataclass
class Episode:
    """What one episode did: its return, moves, the cells visited and how it ended."""

    ret: float = 0.0
    moves: int = 0
    cells: list[Cell] = field(default_factory=list)
    outcome: str | None = None
    """One of :data:`OUTCOMES`; None while it runs, or if it was cut off by an exception."""

    @property
    def treasure(self) -> bool:
        """True if the episode ended on the treasure."""
        return self.outcome == TREASURE


class Listener:
    """Watches :func:`run_episode`; every hook does nothing unless a subclass says otherwise."""

    def on_reset(self, env: gym.Env, obs: np.ndarray, info: dict[str, Any]) -> None:
        """The env was reset: the episode's first observation."""

    def on_decision(self, env: gym.Env, move: int, decision: Decision) -> None:
        """Move number ``move`` (from 1) was chosen and is about to be taken."""

    def on_step(self, env: gym.Env, move: int, step: Step, episode: Episode) -> None:
        """Move number ``move`` was taken; ``episode`` already counts it."""

    def on_end(self, env: gym.Env, episode: Episode) -> None:
        """The episode is over (also when an exception cut it off: ``outcome`` is None)."""


def run_episode(
    env: gym.Env,
    actor: Actor,
    *,
    max_moves: int | None = None,
    seed: int | None = None,
    options: dict | None = None,
    listeners: Iterable[Listener] = (),
) -> Episode:
    """Reset ``env`` and let ``actor`` drive it until the episode ends; returns the episode.

    ``max_moves`` ends the episode as a ``timeout`` after that many moves, for envs without a
    time limit of their own (an env made by :func:`~maze_mujoco.envs.make_env` has one).
    """
    listeners = list(listeners)
    obs, info = env.reset(seed=seed, options=options)
    episode = Episode(cells=[(int(info["cell"][0]), int(info["cell"][1]))])
    for listener in listeners:
        listener.on_reset(env, obs, info)
    try:
        while episode.outcome is None:
            if max_moves is not None and episode.moves >= max_moves:
                episode.outcome = TIMEOUT
                break
            decision = actor(obs)
            if not isinstance(decision, Decision):
                decision = Decision(int(decision))
            for listener in listeners:
                listener.on_decision(env, episode.moves + 1, decision)
            step = step_env(env, obs, decision.action)
            episode.ret += step.reward
            episode.moves += 1
            episode.cells.append(step.cell)
            episode.outcome = step.outcome
            obs = step.next_obs
            for listener in listeners:
                listener.on_step(env, episode.moves, step, episode)
    finally:
        for listener in listeners:
            listener.on_end(env, episode)
    return episode
