"""The DQN agent: a Q-network built from the env's spaces, preallocated replay, the update.

The tutorial's agent with its bugs fixed: one step counter, incremented once per move, drives
the target sync (the tutorial never incremented it and so synced on every gradient step); only
treasure and traps are terminal, a time-out is bootstrapped; the replay buffer is preallocated
arrays sampled with one vectorised index draw instead of ``random.sample`` over a deque.

The network comes from :mod:`maze_mujoco.networks` (an MLP for a vector observation, a CNN for
a grid of channels) and learns through one path for all of them: autograd and
``torch.optim.Adam``. :meth:`DQNAgent.learn` draws a move's batches in one call and values
all their next states with the target network in one pass (it does not change between a
move's gradient steps).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces

from maze_mujoco.networks import NETWORKS, build_network, network_spec

LOSSES = ("mse", "huber")


@dataclass
class AgentConfig:
    """Hyperparameters of the DQN agent."""

    network: str = "auto"
    """Q-network: mlp (vector observations), cnn (a grid of channels) or auto (by the
    observation's shape)."""
    hidden_size: int = 128
    """Units in each of the Q-network's two hidden layers (the CNN's head)."""
    lr: float = 1e-3
    """Adam learning rate."""
    gamma: float = 0.99
    """Discount factor."""
    batch_size: int = 64
    """Transitions per gradient step."""
    buffer_size: int = 20_000
    """Replay buffer capacity in transitions; the oldest are overwritten when it is full."""
    learning_starts: int = 1_000
    """Stored moves before the first gradient step."""
    gradient_steps: int = 1
    """Gradient steps after every move once learning has started."""
    target_sync_every: int = 500
    """Moves between updates of the target network from the online one."""
    target_tau: float = 1.0
    """Weight of the online network in each target update (Polyak averaging, as SB3's tau):
    1 copies it outright, the tutorial's hard sync."""
    max_grad_norm: float | None = None
    """Clip each gradient step's norm to this (None: no clipping, the tutorial's)."""
    action_gap: float = 0.0
    """Advantage learning (Bellemare et al., 2016, "Increasing the Action Gap"): each target is
    lowered by this times how far its action falls short of the best one at ``s`` under the
    target network. The greedy policy stays optimal while the gap between the best move and
    the rest widens, so small fit errors no longer flip it (0: the plain DQN target)."""
    policy_average: float | None = None
    """Act greedily with a moving average of the online network's weights (Polyak-Ruppert
    averaging), this weight given to the online network after every gradient step: Adam never
    stops stepping, and the average cancels that jitter (None: act with the online network,
    the tutorial's)."""
    double_dqn: bool = False
    """Double DQN: the online network picks the next action, the target network values it."""
    epsilon_start: float = 1.0
    """Exploration rate before the first gradient step."""
    epsilon_end: float = 0.1
    """Floor of the exploration rate."""
    epsilon_decay: float = 0.995
    """Factor applied to the exploration rate after every gradient step."""
    loss: str = "mse"
    """TD loss: mse (the tutorial's) or huber."""


# --- pure pieces -----------------------------------------------------------------------------


def td_target(
    reward: torch.Tensor, next_q: torch.Tensor, terminated: torch.Tensor, gamma: float
) -> torch.Tensor:
    """The one-step target ``r + gamma * Q(s', a')``, with no bootstrap where ``terminated``."""
    return reward + gamma * (1.0 - terminated) * next_q


def td_loss(q: torch.Tensor, target: torch.Tensor, kind: str) -> torch.Tensor:
    """The TD loss between ``Q(s, a)`` and its target: ``mse`` (the tutorial's) or ``huber``
    (smooth L1 with beta 1, quadratic inside an error of 1 and linear outside)."""
    if kind == "mse":
        return F.mse_loss(q, target)
    if kind == "huber":
        return F.smooth_l1_loss(q, target)
    raise ValueError(f"loss must be one of {LOSSES}, got {kind!r}")


def epsilon_at(train_steps: int, start: float, end: float, decay: float) -> float:
    """Exploration rate after ``train_steps`` gradient steps: ``start * decay**n``, floored."""
    return max(end, start * decay**train_steps)


def should_sync_target(moves: int, every: int) -> bool:
    """True on the moves where the target network is refreshed: every ``every``-th move."""
    return moves > 0 and moves % every == 0


# --- replay ----------------------------------------------------------------------------------


class ReplayBuffer:
    """A ring of preallocated arrays; ``sample`` draws indices in one call, no per-item work."""

    FIELDS = ("obs", "action", "reward", "next_obs", "terminated")

    def __init__(self, capacity: int, obs_shape: tuple[int, ...] = (2,)):
        """Room for ``capacity`` transitions of observations shaped ``obs_shape`` (float32)."""
        if capacity < 1:
            raise ValueError(f"replay buffer capacity must be at least 1, got {capacity}")
        self.capacity = capacity
        self.obs = np.zeros((capacity, *obs_shape), dtype=np.float32)
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=np.float32)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self, obs: np.ndarray, action: int, reward: float, next_obs: np.ndarray, terminated: bool
    ) -> None:
        """Store one transition, overwriting the oldest once the buffer is full."""
        i = self.pos
        self.obs[i] = obs
        self.action[i] = action
        self.reward[i] = reward
        self.next_obs[i] = next_obs
        self.terminated[i] = float(terminated)
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(
        self, batch_size: int, rng: np.random.Generator, batches: int | None = None
    ) -> tuple[torch.Tensor, ...]:
        """A uniform batch ``(obs, action, reward, next_obs, terminated)`` as tensors; with
        ``batches``, that many batches stacked on a first axis (the same draws as that many
        calls without)."""
        shape = (batch_size,) if batches is None else (batches, batch_size)
        idx = rng.integers(0, self.size, size=shape)
        return (
            torch.from_numpy(self.obs[idx]),
            torch.from_numpy(self.action[idx]),
            torch.from_numpy(self.reward[idx]),
            torch.from_numpy(self.next_obs[idx]),
            torch.from_numpy(self.terminated[idx]),
        )

    def state_dict(self) -> dict[str, Any]:
        """The stored transitions as tensors (loadable with ``weights_only=True``)."""
        n = self.size  # the ring fills from index 0, so the stored rows are the first `size`
        state: dict[str, Any] = {name: torch.from_numpy(getattr(self, name)[:n].copy())
                                 for name in self.FIELDS}  # fmt: skip
        return {**state, "capacity": self.capacity, "pos": self.pos, "size": n}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore transitions saved by :meth:`state_dict` into a buffer of the same capacity."""
        if int(state["capacity"]) != self.capacity or state["obs"].shape[1:] != self.obs.shape[1:]:
            raise ValueError(
                f"replay buffer of capacity {int(state['capacity'])} and observation shape "
                f"{tuple(state['obs'].shape[1:])} does not fit capacity {self.capacity} and "
                f"shape {self.obs.shape[1:]}"
            )
        n = int(state["size"])
        for name in self.FIELDS:
            getattr(self, name)[:n] = state[name].numpy()
        self.pos, self.size = int(state["pos"]), n


# --- the agent -------------------------------------------------------------------------------


class DQNAgent:
    """Epsilon-greedy DQN with a target network, experience replay and Adam.

    The Q-network and the replay buffer take their shapes from ``observation_space`` and
    ``action_space`` (see :func:`~maze_mujoco.networks.network_spec`).
    """

    def __init__(
        self,
        config: AgentConfig,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        seed: int = 0,
    ):
        if config.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {config.loss!r}")
        if config.network not in NETWORKS:
            raise ValueError(f"network must be one of {NETWORKS}, got {config.network!r}")
        self.config = config
        self.spec = network_spec(observation_space, action_space, config.network,
                                 config.hidden_size)  # fmt: skip
        """The network's kind and shapes, as a checkpoint records them."""
        self.n_actions = self.spec["n_actions"]
        self.rng = np.random.default_rng(seed)
        """Exploration and replay sampling: the agent's own generator, never the global one."""
        # Seed the weights without leaving the global torch generator changed.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.online = build_network(self.spec)
            self.target = build_network(self.spec)
        self.target.load_state_dict(self.online.state_dict())
        self.target.requires_grad_(False)
        self.average = None
        """The averaged weights the greedy policy uses, if ``policy_average`` is set."""
        if config.policy_average is not None:
            self.average = build_network(self.spec)
            self.average.load_state_dict(self.online.state_dict())
            self.average.requires_grad_(False)
        # fused: one kernel for all the parameters, the fastest Adam for a network this small.
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=config.lr, fused=True)
        self.buffer = ReplayBuffer(config.buffer_size, tuple(self.spec["obs_shape"]))
        self.moves = 0
        """The one step counter: incremented once per stored move, it drives the target sync."""
        self.train_steps = 0

    @property
    def epsilon(self) -> float:
        """The current exploration rate."""
        c = self.config
        return epsilon_at(self.train_steps, c.epsilon_start, c.epsilon_end, c.epsilon_decay)

    @property
    def learning(self) -> bool:
        """True once enough moves are stored for gradient steps."""
        return len(self.buffer) >= max(self.config.learning_starts, 1)

    @property
    def policy(self) -> torch.nn.Module:
        """The network the greedy policy acts with: the average, or the online network."""
        return self.online if self.average is None else self.average

    @torch.no_grad()
    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q-values of the policy network for one observation or a batch of them."""
        return self.policy(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy()

    def act(self, obs: np.ndarray, greedy: bool = False) -> int:
        """An epsilon-greedy action (the greedy one if ``greedy``)."""
        if not greedy and self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        return int(np.argmax(self.q_values(obs)))

    def observe(
        self,
        obs: np.ndarray,
        action: int,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        between_steps: Callable[[], None] | None = None,
    ) -> float | None:
        """Store a move, learn from replay, sync the target; the mean loss or None if no step.

        ``between_steps`` is called after each gradient step but the last (see :meth:`learn`).
        """
        self.buffer.add(obs, action, reward, next_obs, terminated)
        self.moves += 1
        loss = self.learn(self.config.gradient_steps, between_steps) if self.learning else None
        if should_sync_target(self.moves, self.config.target_sync_every):
            self.sync_target()
        return loss

    @torch.no_grad()
    def sync_target(self) -> None:
        """Move the target network towards the online one by ``target_tau`` (1: a copy)."""
        tau = self.config.target_tau
        if tau >= 1.0:
            self.target.load_state_dict(self.online.state_dict())
            return
        for target, online in zip(self.target.parameters(), self.online.parameters(), strict=True):
            target.lerp_(online, tau)

    def learn(
        self, steps: int = 1, between_steps: Callable[[], None] | None = None
    ) -> float | None:
        """``steps`` gradient steps on replay batches; their mean loss (None for no step).

        The batches are drawn at once and the target network values all their next states in
        one pass. ``between_steps`` runs after each step but the last; the trainer starts
        envs' moves there, and may act.
        """
        if steps < 1:
            return None
        c = self.config
        obs, action, reward, next_obs, terminated = self.buffer.sample(
            c.batch_size, self.rng, steps
        )
        with torch.no_grad():
            if c.action_gap:  # one pass values both ends of every move
                both = self.target(torch.cat((next_obs, obs), dim=1))
                next_q_target, q_target = both[:, : c.batch_size], both[:, c.batch_size :]
                # A move's shortfall from the best move at s, under the target network.
                shortfall = q_target.max(dim=-1).values - q_target.gather(
                    -1, action.unsqueeze(-1)
                ).squeeze(-1)
            else:
                next_q_target = self.target(next_obs)
            if not c.double_dqn:
                targets = td_target(reward, next_q_target.max(dim=-1).values, terminated, c.gamma)
                if c.action_gap:
                    targets = targets - c.action_gap * shortfall
        losses = []
        for i in range(steps):
            if c.double_dqn:  # the online network, as it is at this step, picks a'
                with torch.no_grad():
                    best = self.online(next_obs[i]).argmax(dim=1, keepdim=True)
                    next_q = next_q_target[i].gather(1, best).squeeze(1)
                    target = td_target(reward[i], next_q, terminated[i], c.gamma)
                    if c.action_gap:
                        target = target - c.action_gap * shortfall[i]
            else:
                target = targets[i]
            q = self.online(obs[i]).gather(1, action[i].unsqueeze(1)).squeeze(1)
            loss = td_loss(q, target, c.loss)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if c.max_grad_norm is not None:
                torch.nn.utils.clip_grad_norm_(self.online.parameters(), c.max_grad_norm)
            self.optimizer.step()
            if self.average is not None:
                with torch.no_grad():
                    for avg, p in zip(self.average.parameters(), self.online.parameters(),
                                      strict=True):  # fmt: skip
                        avg.lerp_(p, c.policy_average)
            self.train_steps += 1
            losses.append(loss.detach())
            if between_steps is not None and i + 1 < steps:
                between_steps()
        return float(torch.stack(losses).mean())

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: networks, optimiser, replay, counters, RNG."""
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            **({} if self.average is None else {"average": self.average.state_dict()}),
            "optimizer": self.optimizer.state_dict(),
            "buffer": self.buffer.state_dict(),
            "moves": self.moves,
            "train_steps": self.train_steps,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state saved by :meth:`state_dict` (raises on a network-shape mismatch)."""
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        if self.average is not None:
            self.average.load_state_dict(state["average"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.buffer.load_state_dict(state["buffer"])
        self.moves = int(state["moves"])
        self.train_steps = int(state["train_steps"])
        self.rng.bit_generator.state = state["rng"]
