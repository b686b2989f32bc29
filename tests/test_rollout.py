"""The one episode loop: actors, listeners, outcome labels, used by every consumer."""

from __future__ import annotations

import numpy as np
import pytest

from maze_mujoco.env import FAULTS
from maze_mujoco.envs import make_env
from maze_mujoco.grid import MoveController, make_grid_env
from maze_mujoco.ideal import IdealMazeEnv
from maze_mujoco.layout import load_layout
from maze_mujoco.rollout import (
    OUTCOMES,
    STOPPED,
    TIMEOUT,
    TRAP,
    TREASURE,
    Listener,
    epsilon_greedy,
    greedy,
    outcome_of,
    run_episode,
)
from maze_mujoco.vector import step_and_continue


def bfs_actor(layout):
    return lambda obs: layout.optimal_actions(layout.denormalise(obs))[0]


class Log(Listener):
    """Every hook call, in order."""

    def __init__(self):
        self.calls: list[tuple] = []

    def on_reset(self, env, obs, info):
        self.calls.append(("reset", tuple(info["cell"])))

    def on_decision(self, env, move, decision):
        self.calls.append(("decision", move, decision.action))

    def on_step(self, env, move, step, episode):
        self.calls.append(("step", move, step.cell, episode.moves))

    def on_end(self, env, episode):
        self.calls.append(("end", episode.outcome))


def test_labels_are_one_set_with_every_fault_by_name():
    assert {TREASURE, TRAP, TIMEOUT, STOPPED} <= set(OUTCOMES)
    assert set(FAULTS) <= set(OUTCOMES) and len(set(OUTCOMES)) == len(OUTCOMES)
    layout = load_layout("seed")
    assert outcome_of(layout, (4, 4), True, False, {}) == TREASURE
    assert outcome_of(layout, (1, 1), True, False, {}) == TRAP
    assert outcome_of(layout, (0, 0), False, True, {}) == TIMEOUT
    assert outcome_of(layout, (0, 0), False, True, {"fault": "stuck"}) == "stuck"
    assert outcome_of(layout, (0, 0), False, False, {}) is None


def test_listeners_see_every_move_in_order():
    layout = load_layout("seed")
    log = Log()
    episode = run_episode(IdealMazeEnv(layout), bfs_actor(layout), listeners=[log])
    assert episode.outcome == TREASURE and episode.treasure and episode.moves == 8
    assert episode.cells[0] == (0, 0) and episode.cells[-1] == (4, 4)
    assert episode.ret == pytest.approx(10.0 - 0.1 * 7)
    assert log.calls[0] == ("reset", (0, 0)) and log.calls[-1] == ("end", TREASURE)
    middle = log.calls[1:-1]
    assert [c[0] for c in middle] == ["decision", "step"] * 8
    assert [c[1] for c in middle] == [m for m in range(1, 9) for _ in range(2)]


def test_the_move_limit_is_a_timeout_and_the_env_limit_too():
    layout = load_layout("seed")
    always_up = lambda obs: 0  # noqa: E731  (blocked at the top edge: never ends)
    assert run_episode(IdealMazeEnv(layout), always_up, max_moves=5).outcome == TIMEOUT
    env = make_env("ideal", layout, max_episode_moves=7)
    episode = run_episode(env, always_up)
    assert (episode.outcome, episode.moves) == (TIMEOUT, 7)


def test_a_trap_and_a_physics_fault_are_named():
    layout = load_layout("seed")
    into_trap = run_episode(IdealMazeEnv(layout), lambda obs: 1, options={"start_cell": (1, 0)})
    assert into_trap.outcome == TRAP
    # A timeout far shorter than a move: the robot cannot arrive, and the move says so.
    env = make_grid_env(layout, controller=MoveController(timeout=0.05))
    episode = run_episode(env, lambda obs: 1)
    assert episode.outcome == "stuck" and episode.moves == 1


def test_an_exception_still_ends_the_episode_for_listeners():
    layout = load_layout("seed")
    log = Log()

    def broken(obs):
        raise KeyError("actor broke")

    with pytest.raises(KeyError, match="actor broke"):
        run_episode(IdealMazeEnv(layout), broken, listeners=[log])
    assert log.calls == [("reset", (0, 0)), ("end", None)]


def test_actors_greedy_and_epsilon_greedy():
    q = lambda obs: np.array([0.0, 2.0, 1.0, -1.0])  # noqa: E731
    best = greedy(q)(np.zeros(2))
    assert (best.action, best.explored) == (1, False) and np.array_equal(best.q, q(None))
    rng = np.random.default_rng(0)
    picks = [epsilon_greedy(q, 0.5, rng)(np.zeros(2)) for _ in range(400)]
    explored = [d for d in picks if d.explored]
    assert 120 < len(explored) < 280 and all(d.action == 1 for d in picks if not d.explored)
    assert all(d.epsilon == 0.5 for d in picks)
    random_only = [epsilon_greedy(None, 0.0, rng)(np.zeros(2)) for _ in range(50)]
    assert all(d.explored and d.q is None for d in random_only)
    assert {d.action for d in random_only} == {0, 1, 2, 3}


def test_the_vector_worker_steps_with_the_loops_step():
    layout = load_layout("seed")
    env = make_env("ideal", layout)
    env.reset(seed=0, options={"start_cell": (1, 0)})
    *_, outcome = step_and_continue(env, 1)  # into the trap at (1, 1)
    assert outcome == TRAP
