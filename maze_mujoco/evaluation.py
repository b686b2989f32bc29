"""Greedy evaluation: episodes of the greedy policy, the solved check, and the summary text.

Solved means optimal from everywhere: the greedy action on every free cell that can reach the
treasure lies on a shortest trap-free path (checked on the grid model, one batched forward pass
over the free cells, no physics: its transitions are the physics', which the tests prove), and
the real greedy episode from the start, on the env being trained on, reaches the treasure in
the BFS-optimal number of moves. :class:`SolvedCheck` runs that episode only for a greedy
policy it has not judged before, so a physical check costs physical moves only when the
policy changes.

The ``eval`` block of :func:`evaluate` measures the greedy policy from the start on the given
env, and from every free cell on the ideal grid env (each block names its env): on the
physical env, a bad policy from every cell could cost thousands of physical moves for a number
the grid answers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from maze_mujoco.layout import Cell, Layout, text_map
from maze_mujoco.policy import Encoder, greedy_actions
from maze_mujoco.rollout import Episode, QFunction, greedy, run_episode

RETURN_WINDOW = 20
"""Episodes in the recent-return average shown in the progress bar and its status word."""


def greedy_episode(env: gym.Env, q_fn: QFunction, start: Cell | None = None) -> Episode:
    """Run the greedy policy on ``env`` from ``start`` (default S) until the episode ends."""
    return run_episode(env, greedy(q_fn), options=None if start is None else {"start_cell": start})


def is_optimal(episode: Episode, layout: Layout, start: Cell | None = None) -> bool:
    """True if ``episode`` reached the treasure in the BFS-optimal moves from its start."""
    need = layout.distances_to_treasure().get(start or layout.start)
    return episode.treasure and episode.moves == need


def evaluate(
    q_fn: QFunction,
    layout: Layout,
    env: gym.Env,
    env_name: str,
    ideal_env: gym.Env,
    episodes: int = 1,
) -> dict[str, Any]:
    """The ``eval`` block: the greedy policy from S on ``env`` and from every free cell."""
    runs = [greedy_episode(env, q_fn) for _ in range(episodes)]
    start = {
        "env": env_name,
        "episodes": episodes,
        "success_rate": float(np.mean([e.treasure for e in runs])),
        "optimal_rate": float(np.mean([is_optimal(e, layout) for e in runs])),
        "mean_return": float(np.mean([e.ret for e in runs])),
        "path_length": runs[0].moves,
        "optimal_moves": layout.optimal_moves,
        "path": [list(c) for c in runs[0].cells],
        "outcomes": [e.outcome for e in runs],
    }
    dist = layout.distances_to_treasure()
    cells = list(layout.free_cells)
    per_cell = [greedy_episode(ideal_env, q_fn, c) for c in cells]
    reachable = [(c, e) for c, e in zip(cells, per_cell, strict=True) if c in dist]
    every = {
        "env": "ideal",
        "cells": len(cells),
        "success_rate": float(np.mean([e.treasure for e in per_cell])),
        "optimal_rate": float(np.mean([is_optimal(e, layout, c) for c, e in reachable])),
        "mean_return": float(np.mean([e.ret for e in per_cell])),
        "mean_path_length": float(np.mean([e.moves for e in per_cell])),
        "mean_optimal_moves": float(np.mean([dist[c] for c, _ in reachable])),
    }
    return {"start": start, "all_cells": every}


def optimal_share(policy: dict[Cell, int], layout: Layout) -> float:
    """The share of the cells that can reach the treasure where ``policy`` moves optimally."""
    cells = layout.solvable_cells
    return sum(policy[c] in layout.optimal_actions(c) for c in cells) / len(cells)


@dataclass(frozen=True)
class Check:
    """One solved check of a greedy policy."""

    share: float
    """The share of the solvable cells where the greedy move is optimal (grid model)."""
    solved: bool
    """Optimal from every cell, and the real greedy episode from S on the env is optimal."""


class SolvedCheck:
    """Judges greedy policies; remembers its verdicts on the episode from S by policy.

    ``encode`` gives the observation of a cell (the env's); ``eval_env`` is the env the real
    greedy episode from S runs on. ``eval_moves`` counts the moves those episodes cost.
    """

    MEMORY = 256
    """Verdicts kept (a policy flickering between optimal variants is judged once each)."""

    def __init__(self, layout: Layout, eval_env: gym.Env, encode: Encoder):
        self.layout, self.eval_env, self.encode = layout, eval_env, encode
        self.verdicts: dict[tuple[int, ...], bool] = {}
        self.eval_moves = 0

    def __call__(self, q_fn: QFunction) -> Check:
        """Check the greedy policy of ``q_fn``."""
        policy = greedy_actions(q_fn, self.layout, self.encode)
        share = optimal_share(policy, self.layout)
        if share < 1.0:
            return Check(share, False)
        key = tuple(policy.values())
        if key not in self.verdicts:
            episode = greedy_episode(self.eval_env, q_fn)
            self.eval_moves += episode.moves
            if len(self.verdicts) >= self.MEMORY:
                self.verdicts.pop(next(iter(self.verdicts)))
            self.verdicts[key] = is_optimal(episode, self.layout)
        return Check(share, self.verdicts[key])


def progress_word(returns: list[float], solved: bool, window: int = RETURN_WINDOW) -> str:
    """The tutorial's words for where training stands, from the measured episode returns."""
    if solved:
        return "solved"
    recent, previous = returns[-window:], returns[-2 * window : -window]
    if len(recent) >= window // 2 and np.mean(recent) > 0:
        return "progressing well"  # most recent episodes reached the treasure
    if previous and np.mean(recent) > np.mean(previous) + 0.5:
        return "improving"
    return "still learning"


def summary(metrics: dict[str, Any], layout: Layout, arrows: dict[Cell, int]) -> str:
    """A few lines for a person: solved or not, the evaluation, the policy map."""
    ev = metrics["eval"]
    start, every = ev["start"], ev["all_cells"]
    if metrics.get("solved"):
        head = f"solved in {metrics['moves_to_solve']} moves ({metrics['wall_seconds_to_solve']} s)"
    elif "solved" in metrics:
        head = f"not solved in {metrics['moves']} moves"
    else:
        head = "evaluation"
    lines = [
        head,
        f"from the start ({start['env']}): success {start['success_rate']:.0%}, return "
        f"{start['mean_return']:+.1f}, path {start['path_length']} moves "
        f"(optimal {start['optimal_moves']})",
        f"from all {every['cells']} free cells ({every['env']}): success "
        f"{every['success_rate']:.0%}, optimal {every['optimal_rate']:.0%}, return "
        f"{every['mean_return']:+.1f}",
        text_map(layout, policy=arrows),
    ]
    return "\n".join(lines)
