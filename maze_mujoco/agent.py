"""The DQN agent: Q-network, preallocated replay buffer and the pure pieces of the update.

The tutorial's agent with its bugs fixed: one step counter, incremented once per move, drives
the target sync (the tutorial never incremented it and so synced on every gradient step); only
treasure and traps are terminal, a time-out is bootstrapped; the replay buffer is preallocated
arrays sampled with one vectorised index draw instead of ``random.sample`` over a deque.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

LOSSES = ("mse", "huber")


@dataclass
class AgentConfig:
    """Hyperparameters of the DQN agent."""

    hidden_size: int = 128
    """Units in each of the Q-network's two hidden layers."""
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
    """Moves between copies of the online network into the target network."""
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


def epsilon_at(train_steps: int, start: float, end: float, decay: float) -> float:
    """Exploration rate after ``train_steps`` gradient steps: ``start * decay**n``, floored."""
    return max(end, start * decay**train_steps)


def should_sync_target(moves: int, every: int) -> bool:
    """True on the moves where the target network is refreshed: every ``every``-th move."""
    return moves > 0 and moves % every == 0


# --- network and replay ----------------------------------------------------------------------


class QNetwork(nn.Module):
    """Two hidden layers with ReLU: normalised ``(row, col)`` in, one Q-value per action out."""

    def __init__(self, obs_dim: int = 2, n_actions: int = 4, hidden_size: int = 128):
        super().__init__()
        self.layers = nn.Sequential(
            nn.Linear(obs_dim, hidden_size),
            nn.ReLU(),
            nn.Linear(hidden_size, hidden_size),
            nn.ReLU(),
            nn.Linear(hidden_size, n_actions),
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.layers(obs)


class ReplayBuffer:
    """A ring of preallocated arrays; ``sample`` draws indices in one call, no per-item work."""

    FIELDS = ("obs", "action", "reward", "next_obs", "terminated")

    def __init__(self, capacity: int, obs_dim: int = 2):
        if capacity < 1:
            raise ValueError(f"replay buffer capacity must be at least 1, got {capacity}")
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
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

    def sample(self, batch_size: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        """A uniform batch ``(obs, action, reward, next_obs, terminated)`` as tensors."""
        idx = rng.integers(0, self.size, size=batch_size)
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
    """Epsilon-greedy DQN with a target network, experience replay and Adam."""

    def __init__(self, config: AgentConfig, obs_dim: int = 2, n_actions: int = 4, seed: int = 0):
        if config.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {config.loss!r}")
        self.config = config
        self.n_actions = n_actions
        self.rng = np.random.default_rng(seed)
        """Exploration and replay sampling: the agent's own generator, never the global one."""
        # Seed the weights without leaving the global torch generator changed.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.online = QNetwork(obs_dim, n_actions, config.hidden_size)
            self.target = QNetwork(obs_dim, n_actions, config.hidden_size)
        self.target.load_state_dict(self.online.state_dict())
        self.target.requires_grad_(False)
        # The fused kernel updates all parameters in one call: ~25% off a gradient step here.
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=config.lr, fused=True)
        self.loss_fn = nn.MSELoss() if config.loss == "mse" else nn.SmoothL1Loss()
        self.buffer = ReplayBuffer(config.buffer_size, obs_dim)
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

    @torch.no_grad()
    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q-values of the online network for one observation ``(2,)`` or a batch ``(n, 2)``."""
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        return self.online(x).numpy()

    def act(self, obs: np.ndarray, greedy: bool = False) -> int:
        """An epsilon-greedy action (the greedy one if ``greedy``)."""
        if not greedy and self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        return int(np.argmax(self.q_values(obs)))

    def observe(
        self, obs: np.ndarray, action: int, reward: float, next_obs: np.ndarray, terminated: bool
    ) -> float | None:
        """Store a move, learn from replay, sync the target; the mean loss or None if no step."""
        self.buffer.add(obs, action, reward, next_obs, terminated)
        self.moves += 1
        loss = None
        if self.learning:
            losses = [self.train_step() for _ in range(self.config.gradient_steps)]
            loss = float(np.mean(losses)) if losses else None
        if should_sync_target(self.moves, self.config.target_sync_every):
            self.target.load_state_dict(self.online.state_dict())
        return loss

    def train_step(self) -> float:
        """One gradient step on a replay batch; returns the loss."""
        c = self.config
        obs, action, reward, next_obs, terminated = self.buffer.sample(c.batch_size, self.rng)
        q = self.online(obs).gather(1, action.unsqueeze(1)).squeeze(1)
        with torch.no_grad():
            next_q_all = self.target(next_obs)
            if c.double_dqn:
                best = self.online(next_obs).argmax(dim=1, keepdim=True)
                next_q = next_q_all.gather(1, best).squeeze(1)
            else:
                next_q = next_q_all.max(dim=1).values
            target = td_target(reward, next_q, terminated, c.gamma)
        loss = self.loss_fn(q, target)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.train_steps += 1
        return float(loss.item())

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: networks, optimiser, replay, counters, RNG."""
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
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
        self.optimizer.load_state_dict(state["optimizer"])
        self.buffer.load_state_dict(state["buffer"])
        self.moves = int(state["moves"])
        self.train_steps = int(state["train_steps"])
        self.rng.bit_generator.state = state["rng"]
