"""Vector envs: picklable grid envs, random starts, SAME_STEP transitions, training with N envs."""

from __future__ import annotations

import functools
import pickle

import numpy as np
import pytest
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from maze_mujoco.grid import make_grid_env
from maze_mujoco.layout import load_layout
from maze_mujoco.train import ENV_IDS, preset_config, train
from maze_mujoco.vector import (
    EnvFactory,
    RandomStart,
    env_info,
    make_vector_env,
    step_async,
    transitions,
)


def ideal(**kw):
    return preset_config("default", env="ideal", progress=False, eval_episodes=1, **kw)


def rollout(envs, steps: int, seed: int = 0) -> list[tuple]:
    """Random moves on ``envs``: every transition as plain numbers, in env order."""
    rng = np.random.default_rng(seed)
    obs, _ = envs.reset(seed=seed)
    out = []
    for _ in range(steps):
        actions = rng.integers(4, size=envs.num_envs)
        result = step_async(envs, actions)()
        for t in transitions(obs, actions, result):
            ends = (t.terminated, t.truncated, t.cell)
            out.append((t.env, *t.obs, t.action, t.reward, *t.next_obs, *ends))
        obs = result[0]
    envs.close()
    return out


# --- pure pieces ---------------------------------------------------------------------------


def test_an_ended_episode_keeps_its_last_observation():
    """SAME_STEP hands back the next episode's first obs; the transition must not use it."""
    obs = np.array([[0.0, 0.0], [0.5, 0.5]], dtype=np.float32)
    reset_obs = np.array([[0.25, 0.0], [0.5, 0.75]], dtype=np.float32)
    infos = {
        "cell": np.array([None, (2, 3)], dtype=object),
        "_cell": np.array([True, True]),
        "final_obs": np.array([np.array([1.0, 1.0], dtype=np.float32), None], dtype=object),
        "_final_obs": np.array([True, False]),
        "final_info": {"cell": np.array([(4, 4), None], dtype=object), "_cell": np.array([1, 0])},
        "_final_info": np.array([True, False]),
    }
    result = (reset_obs, np.array([10.0, -0.1]), np.array([True, False]), np.zeros(2, bool), infos)
    ended, going = transitions(obs, np.array([2, 1]), result)
    assert ended.terminated and ended.cell == (4, 4) and ended.reward == 10.0
    assert np.array_equal(ended.next_obs, [1.0, 1.0])  # not the reset observation
    assert not going.terminated and np.array_equal(going.next_obs, reset_obs[1])
    assert going.cell == (2, 3) and going.action == 1 and going.env == 1
    assert env_info(infos, 1) == {"cell": (2, 3)}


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
def test_workers_step_exactly_like_the_trainers_process(kind):
    """Two envs in worker processes give the same transitions as the same two in-process."""
    layout = load_layout("seed")
    factory = EnvFactory(ENV_IDS[kind], layout, 6, random_start=True)
    mode = AutoresetMode.SAME_STEP
    steps = 60 if kind == "ideal" else 12
    here = rollout(SyncVectorEnv([factory] * 2, autoreset_mode=mode), steps)
    workers = make_vector_env(ENV_IDS[kind], layout, 6, 2, random_start=True)
    assert isinstance(workers, AsyncVectorEnv)
    assert rollout(workers, steps) == here
    # every stored move is a move of the grid: none joins the end of one episode to the next
    for _, r, c, action, _, nr, nc, _, _, cell in here:
        assert layout.move(layout.denormalise((r, c)), action) == layout.denormalise((nr, nc))
        assert cell == layout.denormalise((nr, nc))
    assert sum(t[7] or t[8] for t in here) >= 2  # episodes ended, and the envs autoreset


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
        cell, nxt = layout.denormalise(obs), layout.denormalise(next_obs)
        assert not layout.is_terminal(cell)  # no move starts where an episode ended
        assert layout.move(cell, int(action)) == nxt  # nor lands on the next one's start
        assert bool(terminated) == layout.is_terminal(nxt)


def test_two_envs_same_seed_same_weights():
    cfg = ideal(envs=2, seed=5, max_moves=300, keep_going=True)
    (a, m1), (b, m2) = train(cfg), train(cfg)
    for k, v in a.online.state_dict().items():
        assert torch.equal(v, b.online.state_dict()[k]), k
    assert m1["moves"] == m2["moves"] == 300 and m1["episodes"] == m2["episodes"]


def test_envs_must_be_positive():
    with pytest.raises(ValueError, match="--envs must be at least 1"):
        train(ideal(envs=0))
