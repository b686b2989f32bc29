"""Vector envs: picklable grid envs, random starts, the trainer's env pool, training with N envs."""

from __future__ import annotations

import functools
import os
import pickle
import time

import numpy as np
import pytest
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from maze_mujoco import trainer as train_module
from maze_mujoco.config import preset_config
from maze_mujoco.envs import ENV_IDS
from maze_mujoco.grid import make_grid_env
from maze_mujoco.layout import load_layout
from maze_mujoco.observations import CellObservation
from maze_mujoco.trainer import start_run, train, train_run
from maze_mujoco.vector import (
    WORKER_NICE,
    Collector,
    EnvFactory,
    EnvPool,
    Move,
    RandomStart,
    step_and_continue,
)


def ideal(**kw):
    return preset_config("default", env="ideal", progress=False, eval_episodes=1, **kw)


def pool_rollout(pool: EnvPool, moves: int, seed: int = 0) -> dict[int, list[tuple]]:
    """At least ``moves`` random moves of every env of ``pool``, each env's in order."""
    rngs = [np.random.default_rng(seed + i) for i in range(pool.num_envs)]
    out: dict[int, list[tuple]] = {i: [] for i in range(pool.num_envs)}
    for i, obs in enumerate(pool.reset(seed=seed)):
        pool.send(i, obs, int(rngs[i].integers(4)))
    while min(len(v) for v in out.values()) < moves:
        for m in pool.wait():
            out[m.env].append(
                (*m.obs, m.action, m.reward, *m.next_obs, m.terminated, m.truncated, m.cell)
            )
            pool.send(m.env, m.following, int(rngs[m.env].integers(4)))
    pool.close()
    return out


# --- pure pieces ---------------------------------------------------------------------------


def test_an_ended_episode_keeps_its_last_observation():
    """The move that ends an episode stores its own last obs, and the env goes on from a reset."""
    env = make_grid_env("seed")
    env.reset(seed=0, options={"start_cell": (4, 3)})
    next_obs, reward, terminated, truncated, cell, following, outcome = step_and_continue(env, 1)
    assert (reward, terminated, truncated, cell, outcome) == (10.0, True, False, (4, 4), "treasure")
    assert np.array_equal(next_obs, [1.0, 1.0])  # the treasure, not the new start
    assert np.array_equal(following, [0.0, 0.0])  # the env was reset to S
    next_obs, _, terminated, _, cell, following, _ = step_and_continue(env, 1)
    assert not terminated and cell == (0, 1) and np.array_equal(next_obs, following)


def test_random_start_is_seeded_and_overridable():
    layout = load_layout("walls")

    def starts(seed):
        env = RandomStart(make_grid_env(layout))
        first = [env.reset(seed=seed)[1]["cell"]]
        return first + [env.reset()[1]["cell"] for _ in range(40)]

    a = starts(0)
    assert a == starts(0) and a != starts(1)
    assert set(a) <= set(layout.free_cells) and len(set(a)) > 5
    env = RandomStart(make_grid_env(layout))
    assert env.reset(seed=0, options={"start_cell": layout.start})[1]["cell"] == layout.start


def test_grid_envs_and_factories_pickle():
    env = make_grid_env("seed")
    env.reset(seed=0)
    env.step(1)
    copy = pickle.loads(pickle.dumps(env))
    assert copy.step(2)[4]["cell"] == env.step(2)[4]["cell"]
    factory = EnvFactory(ENV_IDS["physical"], load_layout("seed"), 100, random_start=True)
    assert pickle.loads(pickle.dumps(factory)) == factory


# --- vector envs ---------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["ideal", "physical"])
def test_pool_workers_step_exactly_like_envs_in_process(kind):
    """Each env of a two-worker pool makes the same moves as the same env stepped in process."""
    layout = load_layout("seed")
    factory = EnvFactory(ENV_IDS[kind], layout, 6, random_start=True)
    moves = 30 if kind == "ideal" else 7
    workers = pool_rollout(EnvPool(factory, 2), moves)
    for i in range(2):
        alone = pool_rollout(EnvPool(factory, 1), moves, seed=i)[0]
        assert workers[i][:moves] == alone[:moves]
    for env_moves in workers.values():  # no stored move joins one episode to the next
        for r, c, action, _, nr, nc, _, _, cell in env_moves:
            assert layout.move(layout.denormalise((r, c)), action) == layout.denormalise((nr, nc))
            assert cell == layout.denormalise((nr, nc))
    assert sum(t[6] or t[7] for moves_ in workers.values() for t in moves_) >= 2


def test_gymnasium_vector_envs_step_the_grid_env():
    """The grid env in Gymnasium's own vector envs: in process and in workers, same moves."""
    factory = EnvFactory(ENV_IDS["physical"], load_layout("seed"), 6, random_start=True)
    results = []
    for envs in (
        SyncVectorEnv([factory] * 2, autoreset_mode=AutoresetMode.SAME_STEP),
        AsyncVectorEnv([factory] * 2, autoreset_mode=AutoresetMode.SAME_STEP),
    ):
        obs, _ = envs.reset(seed=3)
        rows = [obs.copy()]
        for action in ([1, 2], [2, 1], [1, 1], [2, 2]):
            obs, reward, terminated, truncated, _ = envs.step(np.array(action))
            rows.append(np.concatenate([obs.ravel(), reward, terminated, truncated]))
        envs.close()
        results.append(np.concatenate([np.ravel(r) for r in rows]))
    np.testing.assert_array_equal(*results)


def test_workers_render_lazily_in_their_own_process():
    """A renderer is made in the worker that renders (forkserver: no GL state inherited)."""
    make = functools.partial(make_grid_env, "tiny", render_mode="rgb_array", width=64, height=48)
    envs = AsyncVectorEnv([make, make], context="forkserver")
    try:
        envs.reset(seed=0)
        assert envs.get_attr("_renderer") == (None, None)
        frames = envs.render()
        assert [f.shape for f in frames] == [(48, 64, 3)] * 2 and frames[0].std() > 0
    finally:
        envs.close()


# --- training with N envs ------------------------------------------------------------------


def test_two_envs_train_to_solved_and_store_no_cross_episode_move():
    layout = load_layout("seed")
    agent, metrics = train(ideal(envs=2, seed=0, max_moves=8_000))
    assert metrics["solved"] and metrics["moves_to_solve"] == agent.moves
    assert metrics["eval"]["start"]["path_length"] == layout.optimal_moves
    buf, n = agent.buffer, len(agent.buffer)
    assert n == agent.moves and metrics["episodes"] > 10
    for obs, action, next_obs, terminated in zip(
        buf.obs[:n], buf.action[:n], buf.next_obs[:n], buf.terminated[:n], strict=True
    ):
        cell, nxt = (
            CellObservation(layout, "onehot").cell(obs),
            CellObservation(layout, "onehot").cell(next_obs),
        )
        assert not layout.is_terminal(cell)  # no move starts where an episode ended
        assert layout.move(cell, int(action)) == nxt  # nor lands on the next one's start
        assert bool(terminated) == layout.is_terminal(nxt)


class FakePool:
    """Two envs in 'workers' whose moves finish when the test says so."""

    num_envs, in_workers = 2, True

    def __init__(self):
        self.sent: list[tuple[int, float, int]] = []
        self.finished: list[Move] = []

    def send(self, i, obs, action):
        self.sent.append((i, float(obs[0]), action))

    def finish(self, i: int, following: float) -> None:
        obs = np.zeros(2, np.float32)
        self.finished.append(
            Move(i, obs, 0, -0.1, obs, False, False, (0, 0), np.full(2, following))
        )

    def poll(self):
        done, self.finished = self.finished, []
        return done

    wait = poll


def test_collector_lets_each_env_run_ahead_by_at_most_ahead_moves():
    pool = FakePool()
    collector = Collector(pool, act=lambda obs: 7, ahead=1)
    collector.start([np.zeros(2), np.zeros(2)])
    assert pool.sent == [(0, 0.0, 7), (1, 0.0, 7)]
    pool.finish(0, 1.0)
    first = collector.next()
    assert pool.sent[-1] == (0, 1.0, 7)  # env 0 goes on at once: one move waiting is allowed
    pool.finish(0, 2.0)
    pool.finish(1, 3.0)
    collector.poll()  # between gradient steps: env 1 goes on, env 0 would be two ahead: it waits
    assert pool.sent[-1] == (1, 3.0, 7) and collector.paused == {0}
    collector.learned(first)
    assert pool.sent[-1] == (0, 2.0, 7) and collector.paused == set()
    assert [m.following[0] for m in collector.waiting] == [2.0, 3.0]


def test_collector_in_process_order_is_learn_then_act():
    pool = FakePool()
    pool.in_workers = False
    collector = Collector(pool, act=lambda obs: 5)
    assert collector.ahead == 0
    collector.start([np.zeros(2), np.zeros(2)])
    pool.finish(1, 4.0)
    move = collector.next()
    assert len(pool.sent) == 2 and collector.paused == {1}  # no action before it is learned
    collector.learned(move)
    assert pool.sent[-1] == (1, 4.0, 5)


@pytest.mark.parametrize("envs", [1, 2])
def test_envs_wait_for_the_learner_only_when_ahead(envs, monkeypatch):
    """In process a move is learned from before its env acts again (the tutorial's order); with
    workers, at every learning step each env simulates or is paused one move ahead, and the
    learner takes arriving moves between its gradient steps."""
    collectors: list[Collector] = []

    class Watched(Collector):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            collectors.append(self)

    monkeypatch.setattr(train_module, "Collector", Watched)
    run = start_run(ideal(envs=envs, seed=2, max_moves=200, keep_going=True))
    seen: list[tuple[int, int, bool]] = []
    observe = run.agent.observe

    def watched(*args, **kwargs):
        (c,) = collectors
        seen.append((run.env.in_flight, len(c.paused), args[-1] is not None))
        return observe(*args, **kwargs)

    monkeypatch.setattr(run.agent, "observe", watched)
    train_run(run)
    assert len(seen) == 200
    assert all(flying + paused == envs for flying, paused, _ in seen)
    if envs == 1:
        assert {flying for flying, _, _ in seen} == {0}
        assert not any(polls for *_, polls in seen)
    else:
        assert all(polls for *_, polls in seen)
        assert max(flying for flying, _, _ in seen) == 2


def test_workers_yield_to_the_learner():
    pool = EnvPool(EnvFactory(ENV_IDS["ideal"], load_layout("seed"), 6), 2)
    try:
        pool.reset(seed=0)  # the workers are up
        mine = os.getpriority(os.PRIO_PROCESS, 0)
        assert [os.getpriority(os.PRIO_PROCESS, p.pid) for p in pool._procs] == [
            min(19, mine + WORKER_NICE)
        ] * 2
    finally:
        pool.close()


def test_pool_poll_does_not_block():
    layout = load_layout("seed")
    alone = EnvPool(EnvFactory(ENV_IDS["ideal"], layout, 6), 1)
    obs = alone.reset(seed=0)[0]
    alone.send(0, obs, 3)
    assert alone.poll() == [] and alone.in_flight == 1  # in process, moves happen in wait()
    assert [m.action for m in alone.wait()] == [3] and alone.in_flight == 0
    alone.close()
    pool = EnvPool(EnvFactory(ENV_IDS["ideal"], layout, 6), 2)
    try:
        obs = pool.reset(seed=0)
        assert pool.poll() == []  # nothing in flight
        pool.send(1, obs[1], 3)
        moves: list = []
        for _ in range(1_000):
            moves += pool.poll()
            if moves:
                break
            time.sleep(0.005)
        assert [(m.env, m.action) for m in moves] == [(1, 3)] and pool.in_flight == 0
    finally:
        pool.close()


def test_one_env_same_seed_same_weights():
    import torch

    cfg = ideal(envs=1, seed=5, max_moves=300, keep_going=True)
    (a, m1), (b, m2) = train(cfg), train(cfg)
    for k, v in a.online.state_dict().items():
        assert torch.equal(v, b.online.state_dict()[k]), k
    assert m1["moves"] == m2["moves"] == 300 and m1["episodes"] == m2["episodes"]


def test_two_envs_spread_the_moves_over_both():
    agent, metrics = train(ideal(envs=2, seed=1, max_moves=400, keep_going=True))
    assert metrics["moves"] == agent.moves == 400 and metrics["episodes"] > 4


def test_envs_must_be_positive():
    with pytest.raises(ValueError, match="--envs must be at least 1"):
        train(ideal(envs=0))
