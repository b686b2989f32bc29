"""Unit tests for the DQN's pure pieces, replay buffer and agent."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from gymnasium import spaces
from hypothesis import given
from hypothesis import strategies as st

from maze_mujoco.agent import (
    AgentConfig,
    DQNAgent,
    ReplayBuffer,
    epsilon_at,
    should_sync_target,
    td_loss,
    td_target,
)
from maze_mujoco.networks import build_network, cnn_layers, network_spec

GRID_OBS = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
"""The tutorial's normalised (row, col)."""
MOVES = spaces.Discrete(4)


def agent_for(cfg: AgentConfig, seed: int = 0, obs_space: spaces.Box = GRID_OBS) -> DQNAgent:
    return DQNAgent(cfg, obs_space, MOVES, seed=seed)


def test_td_target_bootstraps_unless_terminated():
    reward = torch.tensor([-0.1, 10.0, -10.0, -0.1])
    next_q = torch.tensor([5.0, 7.0, 3.0, 2.0])
    terminated = torch.tensor([0.0, 1.0, 1.0, 0.0])
    target = td_target(reward, next_q, terminated, gamma=0.9)
    torch.testing.assert_close(target, torch.tensor([-0.1 + 4.5, 10.0, -10.0, -0.1 + 1.8]))


def test_td_target_gamma_zero_is_the_reward():
    reward = torch.tensor([1.0, -2.0])
    assert torch.equal(td_target(reward, torch.tensor([9.0, 9.0]), torch.zeros(2), 0.0), reward)


def test_epsilon_schedule_is_the_tutorials():
    assert epsilon_at(0, 1.0, 0.1, 0.995) == 1.0
    assert epsilon_at(1, 1.0, 0.1, 0.995) == pytest.approx(0.995)
    assert epsilon_at(100, 1.0, 0.1, 0.995) == pytest.approx(0.995**100)
    assert epsilon_at(10_000, 1.0, 0.1, 0.995) == 0.1
    # 0.995**n first drops below 0.1 at n = 460: the floor holds from there.
    assert epsilon_at(459, 1.0, 0.1, 0.995) > 0.1
    assert epsilon_at(460, 1.0, 0.1, 0.995) == 0.1


@given(st.integers(0, 5_000), st.floats(0.9, 1.0), st.floats(0.0, 0.5))
def test_epsilon_is_monotone_and_bounded(n, decay, end):
    eps, nxt = epsilon_at(n, 1.0, end, decay), epsilon_at(n + 1, 1.0, end, decay)
    assert end <= nxt <= eps <= 1.0


def test_target_sync_cadence_is_not_every_step():
    synced = [m for m in range(0, 2_001) if should_sync_target(m, 500)]
    assert synced == [500, 1000, 1500, 2000]
    assert not should_sync_target(0, 500)
    assert all(should_sync_target(m, 1) for m in range(1, 10))


def test_agent_syncs_target_only_on_its_cadence():
    cfg = AgentConfig(learning_starts=1, batch_size=4, target_sync_every=10, lr=1e-2)
    agent = agent_for(cfg)
    rng = np.random.default_rng(1)

    def same() -> bool:
        online, target = agent.online.state_dict(), agent.target.state_dict()
        return all(torch.equal(online[k], target[k]) for k in online)

    history = []
    for _ in range(25):
        obs = rng.random(2).astype(np.float32)
        agent.observe(obs, int(rng.integers(4)), -0.1, rng.random(2), False)
        history.append((agent.moves, same()))
    assert agent.moves == 25 and agent.train_steps == 25
    assert [m for m, s in history if s] == [10, 20]


def test_replay_buffer_wraps_around():
    buf = ReplayBuffer(capacity=3, obs_shape=(2,))
    for i in range(5):
        buf.add(np.full(2, i), i % 4, float(i), np.full(2, i + 1), i == 4)
    assert len(buf) == 3 and buf.pos == 2
    # Slots 0 and 1 were overwritten by moves 3 and 4; slot 2 still holds move 2.
    assert buf.reward.tolist() == [3.0, 4.0, 2.0]
    assert buf.obs[:, 0].tolist() == [3.0, 4.0, 2.0]
    assert buf.terminated.tolist() == [0.0, 1.0, 0.0]
    obs, action, reward, next_obs, terminated = buf.sample(256, np.random.default_rng(0))
    assert set(reward.tolist()) == {2.0, 3.0, 4.0}
    assert obs.dtype == torch.float32 and action.dtype == torch.int64 and obs.shape == (256, 2)
    torch.testing.assert_close(next_obs[:, 0], obs[:, 0] + 1)


def test_replay_buffer_samples_only_stored_moves():
    buf = ReplayBuffer(capacity=100)
    buf.add(np.zeros(2), 1, -0.1, np.ones(2), False)
    buf.add(np.ones(2), 2, 10.0, np.ones(2), True)
    _, action, *_ = buf.sample(64, np.random.default_rng(0))
    assert set(action.tolist()) <= {1, 2}


def test_replay_buffer_state_round_trip():
    buf = ReplayBuffer(capacity=4)
    for i in range(6):
        buf.add(np.full(2, i), i % 4, float(i), np.full(2, i), i % 2 == 0)
    other = ReplayBuffer(capacity=4)
    other.load_state_dict(buf.state_dict())
    for name in ReplayBuffer.FIELDS:
        assert np.array_equal(getattr(other, name), getattr(buf, name))
    assert (other.pos, other.size) == (buf.pos, buf.size)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(capacity=5).load_state_dict(buf.state_dict())


@pytest.mark.parametrize(("kind", "reference"), [("mse", F.mse_loss), ("huber", F.smooth_l1_loss)])
def test_td_loss_is_torchs(kind, reference):
    q = torch.tensor([-3.0, -1.0, -0.4, 0.0, 0.2, 1.0, 2.5])
    target = torch.zeros_like(q)
    torch.testing.assert_close(td_loss(q, target, kind), reference(q, target))
    with pytest.raises(ValueError, match="loss must be one of"):
        td_loss(q, target, "l1")


def test_the_network_follows_the_observation_space():
    vector = network_spec(GRID_OBS, MOVES)
    assert vector == {"kind": "mlp", "obs_shape": [2], "n_actions": 4, "hidden_size": 128}
    one_hot = network_spec(spaces.Box(0, 1, (25,), np.float32), MOVES, hidden_size=16)
    assert build_network(one_hot)(torch.zeros(7, 25)).shape == (7, 4)
    grid = network_spec(spaces.Box(0, 1, (5, 9, 9), np.float32), MOVES)
    assert grid["kind"] == "cnn"
    net = build_network(grid)
    assert net(torch.zeros(5, 9, 9)).shape == (4,) and net(torch.zeros(3, 5, 9, 9)).shape == (3, 4)
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == cnn_layers(9, 9) and 1 + 2 * len(convs) >= 9  # sees the whole grid
    flat = network_spec(spaces.Box(0, 1, (3, 4), np.float32), MOVES)
    assert flat["kind"] == "mlp" and build_network(flat)(torch.zeros(2, 3, 4)).shape == (2, 4)
    for bad in (spaces.Discrete(5), spaces.Box(0, 1, (2,), np.float32)):
        with pytest.raises(ValueError, match="needs a"):
            network_spec(bad, bad)
    with pytest.raises(ValueError, match="cnn network needs"):
        network_spec(GRID_OBS, MOVES, kind="cnn")


def test_the_agent_and_replay_take_their_shapes_from_the_spaces():
    space = spaces.Box(0, 1, (5, 7, 7), np.float32)
    agent = agent_for(AgentConfig(learning_starts=2, batch_size=2, buffer_size=10), obs_space=space)
    assert agent.buffer.obs.shape == (10, 5, 7, 7) and agent.spec["kind"] == "cnn"
    obs = space.sample()
    for _ in range(3):
        agent.observe(obs, 1, -0.1, obs, False)
    assert agent.train_steps > 0 and agent.q_values(obs).shape == (4,)


def test_replay_batches_at_once_are_the_same_draws():
    buf = ReplayBuffer(capacity=50)
    for i in range(40):
        buf.add(np.full(2, i), i % 4, float(i), np.full(2, i + 1), i % 3 == 0)
    rng = np.random.default_rng(3)
    one_by_one = [buf.sample(8, rng) for _ in range(3)]
    stacked = buf.sample(8, np.random.default_rng(3), batches=3)
    for field, batch in zip(ReplayBuffer.FIELDS, stacked, strict=True):
        assert batch.shape[:2] == (3, 8), field
        assert torch.equal(batch, torch.stack([b[ReplayBuffer.FIELDS.index(field)]
                                               for b in one_by_one]))  # fmt: skip


def reference_step(online, target, optimizer, batch, cfg: AgentConfig) -> None:
    """The textbook DQN step, one batch at a time: autograd and ``torch.optim.Adam``."""
    obs, action, reward, next_obs, terminated = batch
    q = online(obs).gather(1, action.unsqueeze(1)).squeeze(1)
    with torch.no_grad():
        next_all = target(next_obs)
        if cfg.double_dqn:
            next_q = next_all.gather(1, online(next_obs).argmax(1, keepdim=True)).squeeze(1)
        else:
            next_q = next_all.max(1).values
        y = td_target(reward, next_q, terminated, cfg.gamma)
    loss = (F.mse_loss if cfg.loss == "mse" else F.smooth_l1_loss)(q, y)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()


@pytest.mark.parametrize("double", [False, True])
@pytest.mark.parametrize("loss", ["mse", "huber"])
def test_learn_is_the_textbook_dqn_step(double, loss):
    """``DQNAgent.learn`` (a move's batches drawn at once, one target pass) against the textbook
    step on the same replay batches, one by one: the same weights, move after move."""
    cfg = AgentConfig(lr=3e-3, batch_size=16, double_dqn=double, loss=loss, hidden_size=32)
    agent = agent_for(cfg, seed=4)
    rng = np.random.default_rng(0)
    for _ in range(60):
        agent.buffer.add(rng.random(2), int(rng.integers(4)), float(rng.normal(0, 5)),
                         rng.random(2), bool(rng.random() < 0.3))  # fmt: skip
    online, target = build_network(agent.spec), build_network(agent.spec)
    online.load_state_dict(agent.online.state_dict())
    target.load_state_dict(agent.target.state_dict())
    optimizer = torch.optim.Adam(online.parameters(), lr=cfg.lr, fused=True)
    sampler = np.random.default_rng(0)
    for move in range(6):
        sampler.bit_generator.state = agent.rng.bit_generator.state
        batches = agent.buffer.sample(cfg.batch_size, sampler, batches=3)
        agent.learn(3)
        for i in range(3):
            reference_step(online, target, optimizer, [b[i] for b in batches], cfg)
        for ours, theirs in zip(agent.online.parameters(), online.parameters(), strict=True):
            torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-6, msg=f"move {move}")
    assert agent.train_steps == 18


def test_between_steps_runs_between_gradient_steps():
    agent = agent_for(AgentConfig(learning_starts=1, gradient_steps=4, batch_size=4))
    calls: list[int] = []
    agent.observe(np.zeros(2), 1, -0.1, np.ones(2), False, lambda: calls.append(agent.train_steps))
    assert calls == [1, 2, 3] and agent.train_steps == 4


def test_same_seed_same_network_and_no_global_rng_use():
    torch.manual_seed(123)
    before = torch.random.get_rng_state()
    a, b = agent_for(AgentConfig(), seed=7), agent_for(AgentConfig(), seed=7)
    assert torch.equal(torch.random.get_rng_state(), before)
    for k, v in a.online.state_dict().items():
        assert torch.equal(v, b.online.state_dict()[k])
    c = agent_for(AgentConfig(), seed=8)
    assert not torch.equal(a.online.layers[0].weight, c.online.layers[0].weight)


@pytest.mark.parametrize("double", [False, True])
def test_agent_learns_a_one_step_value(double):
    """A terminal +10 transition: Q(s, a) must approach 10 for that action."""
    cfg = AgentConfig(learning_starts=1, batch_size=8, lr=1e-2, double_dqn=double)
    agent = agent_for(cfg)
    obs = np.array([0.25, 0.75], dtype=np.float32)
    for _ in range(300):
        agent.observe(obs, 2, 10.0, np.array([1.0, 1.0]), True)
    assert agent.q_values(obs)[2] == pytest.approx(10.0, abs=0.5)
    assert agent.act(obs, greedy=True) == 2


def test_exploration_respects_epsilon():
    agent = agent_for(AgentConfig(epsilon_start=1.0))
    actions = {agent.act(np.zeros(2, dtype=np.float32)) for _ in range(200)}
    assert actions == {0, 1, 2, 3}
    greedy = agent_for(AgentConfig(epsilon_start=0.0, epsilon_end=0.0))
    assert len({greedy.act(np.zeros(2, dtype=np.float32)) for _ in range(50)}) == 1


def test_bad_loss_is_rejected():
    with pytest.raises(ValueError, match="loss must be one of"):
        agent_for(AgentConfig(loss="l1"))


# --- the levers of a stable learner ----------------------------------------------------------


def filled(cfg: AgentConfig, seed: int = 0, moves: int = 80) -> DQNAgent:
    agent = agent_for(cfg, seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(moves):
        agent.buffer.add(rng.random(2), int(rng.integers(4)), float(rng.normal(0, 5)),
                         rng.random(2), bool(rng.random() < 0.3))  # fmt: skip
    return agent


def test_the_policy_average_follows_the_online_network_by_its_weight():
    cfg = AgentConfig(batch_size=8, policy_average=0.25, lr=1e-2)
    agent = filled(cfg)
    start = [p.clone() for p in agent.average.parameters()]
    agent.learn(1)
    for avg, before, online in zip(agent.average.parameters(), start, agent.online.parameters(),
                                   strict=True):  # fmt: skip
        torch.testing.assert_close(avg, before + 0.25 * (online - before))
    obs = np.zeros(2, dtype=np.float32)
    with torch.no_grad():
        assert np.allclose(agent.q_values(obs), agent.average(torch.from_numpy(obs)).numpy())
    assert agent.policy is agent.average and agent_for(AgentConfig()).policy is not None
    other = agent_for(cfg, seed=1)
    other.load_state_dict(agent.state_dict())
    pairs = zip(other.average.parameters(), agent.average.parameters(), strict=True)
    assert all(torch.equal(a, b) for a, b in pairs)


def test_a_soft_target_update_moves_by_tau():
    agent = filled(AgentConfig(batch_size=8, target_tau=0.1, lr=1e-2))
    agent.learn(3)
    before = [p.clone() for p in agent.target.parameters()]
    agent.sync_target()
    for tgt, old, online in zip(agent.target.parameters(), before, agent.online.parameters(),
                                strict=True):  # fmt: skip
        torch.testing.assert_close(tgt, old + 0.1 * (online - old))


@pytest.mark.parametrize("clip", [None, 0.05])
def test_gradient_clipping_bounds_the_gradient_norm(clip):
    agent = filled(AgentConfig(batch_size=16, max_grad_norm=clip))
    norms: list[float] = []
    real = agent.optimizer.step

    def spy():
        grads = [p.grad for p in agent.online.parameters()]
        norms.append(float(torch.linalg.vector_norm(torch.cat([g.flatten() for g in grads]))))
        real()

    agent.optimizer.step = spy
    agent.learn(5)
    assert len(norms) == 5
    if clip is None:
        assert max(norms) > 0.05  # these batches' gradients are larger than the clip below
    else:
        assert max(norms) <= clip * (1 + 1e-4)


@pytest.mark.parametrize("double", [False, True])
def test_action_gap_lowers_the_targets_of_moves_short_of_the_best(double):
    """Advantage learning: the target of (s, a) drops by alpha * (max_b Q(s, b) - Q(s, a))."""
    cfg = AgentConfig(batch_size=4, lr=1e-9, action_gap=0.5, double_dqn=double, gamma=0.0)
    agent = filled(cfg, moves=4)
    agent.buffer.reward[:4] = 1.0
    seen = {}
    real = agent.optimizer.step

    def spy():
        seen["grad"] = [p.grad.clone() for p in agent.online.parameters()]
        real()

    agent.optimizer.step = spy
    agent.rng = np.random.default_rng(5)
    idx = np.random.default_rng(5).integers(0, 4, size=(1, 4))[0]
    agent.learn(1)
    obs = torch.from_numpy(agent.buffer.obs[idx])
    action = torch.from_numpy(agent.buffer.action[idx])
    with torch.no_grad():
        q_t = agent.target(obs)
        shortfall = q_t.max(1).values - q_t.gather(1, action.unsqueeze(1)).squeeze(1)
    target = 1.0 - 0.5 * shortfall  # gamma 0: the reward, lowered by the shortfall
    probe = build_network(agent.spec)
    probe.load_state_dict(agent.online.state_dict())
    # The gradient the agent took is the MSE gradient towards that target (lr ~ 0: unchanged).
    q = probe(obs).gather(1, action.unsqueeze(1)).squeeze(1)
    F.mse_loss(q, target).backward()
    for ours, theirs in zip(seen["grad"], probe.parameters(), strict=True):
        torch.testing.assert_close(ours, theirs.grad, rtol=1e-4, atol=1e-6)
