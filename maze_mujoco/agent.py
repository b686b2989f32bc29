"""The DQN agent: Q-network, preallocated replay buffer and the pure pieces of the update.

The tutorial's agent with its bugs fixed: one step counter, incremented once per move, drives
the target sync (the tutorial never incremented it and so synced on every gradient step); only
treasure and traps are terminal, a time-out is bootstrapped; the replay buffer is preallocated
arrays sampled with one vectorised index draw instead of ``random.sample`` over a deque.

A gradient step of this tiny network is mostly framework overhead, paid for every move the
robot makes, so :meth:`DQNAgent.learn` draws a move's batches at once, values their next
states with the target network in one pass, and backpropagates by hand
(:meth:`QNetwork.gradients`) into a fused Adam: the same weights as autograd and
``torch.optim.Adam`` (tested), at about three quarters of the time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.optim.adam import adam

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


def td_loss(error: torch.Tensor, kind: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The TD loss of the errors ``Q(s, a) - target`` of a batch and its gradient per error.

    ``mse``: ``mean(e**2)``, gradient ``2 e / n``. ``huber`` (smooth L1 with beta 1, as
    ``F.smooth_l1_loss``): ``e**2 / 2`` inside ``|e| < 1``, ``|e| - 1/2`` outside, averaged;
    gradient ``clamp(e, -1, 1) / n``.
    """
    n = error.numel()
    if kind == "mse":
        return error.square().mean(), error * (2.0 / n)
    if kind == "huber":
        return F.smooth_l1_loss(error, torch.zeros_like(error)), error.clamp(-1.0, 1.0) / n
    raise ValueError(f"loss must be one of {LOSSES}, got {kind!r}")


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
        self.linears = [m for m in self.layers if isinstance(m, nn.Linear)]
        """The Linear layers, input to output (the same modules as in ``layers``)."""

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        # The layers' maths without their module calls: at this size a module call's Python
        # costs about as much as the layer's matmul.
        *hidden, out = self.linears
        x = obs
        for layer in hidden:
            x = torch.relu(F.linear(x, layer.weight, layer.bias))
        return F.linear(x, out.weight, out.bias)

    def activations(self, obs: torch.Tensor) -> list[torch.Tensor]:
        """The input of every Linear layer and the output, for a batch ``(n, obs_dim)``."""
        *hidden, out = self.linears
        xs = [obs]
        for layer in hidden:
            xs.append(torch.addmm(layer.bias, xs[-1], layer.weight.t()).relu_())
        xs.append(torch.addmm(out.bias, xs[-1], out.weight.t()))
        return xs

    def gradients(self, xs: list[torch.Tensor], grad_out: torch.Tensor) -> list[torch.Tensor]:
        """Backpropagation by hand: the gradient of ``sum(grad_out * output)`` for every
        parameter, in ``parameters()`` order, from the :meth:`activations` ``xs``.

        What autograd computes (tested), with fewer tensor operations and no graph: for
        ``y = x @ W.T + b``, ``dW = g.T @ x``, ``db = g.sum(0)``, ``dx = g @ W``, and a ReLU
        passes the gradient only where its output is positive.
        """
        grads: list[torch.Tensor] = []
        g = grad_out
        layers = self.linears
        for i in reversed(range(len(layers))):
            grads[:0] = [g.t() @ xs[i], g.sum(0)]
            if i > 0:  # xs[i] is the ReLU output that fed layer i
                g = (g @ layers[i].weight).masked_fill_(xs[i] <= 0, 0.0)
        return grads


class Adam:
    """Adam on a fixed list of parameters, through PyTorch's fused kernel.

    The update of ``torch.optim.Adam(params, lr, fused=True)``, bit for bit (tested), called
    through its functional form ``torch.optim.adam.adam``: without the optimiser object's
    per-step Python (hooks, parameter groups, lazy state, zeroing ``.grad``). With the module
    calls :class:`QNetwork` skips, that is about a sixth of a gradient step of this network.
    Gradients come in as a list, from ``torch.autograd.grad``.
    """

    def __init__(
        self, params: list[nn.Parameter], lr: float, betas=(0.9, 0.999), eps: float = 1e-8
    ):
        self.params = list(params)
        self.lr, self.betas, self.eps = lr, betas, eps
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]
        self.step_count = [torch.zeros((), dtype=torch.float32) for _ in self.params]

    @torch.no_grad()
    def step(self, grads: list[torch.Tensor]) -> None:
        """Move every parameter along its gradient in ``grads`` (same order as the params)."""
        adam(
            self.params, grads, self.exp_avg, self.exp_avg_sq, [], self.step_count, fused=True,
            amsgrad=False, beta1=self.betas[0], beta2=self.betas[1], lr=self.lr,
            weight_decay=0.0, eps=self.eps, maximize=False,
        )  # fmt: skip

    def state_dict(self) -> dict[str, list[torch.Tensor]]:
        """The moment estimates and step counts, as tensors (loadable with ``weights_only``)."""
        return {
            "exp_avg": [t.clone() for t in self.exp_avg],
            "exp_avg_sq": [t.clone() for t in self.exp_avg_sq],
            "step": [t.clone() for t in self.step_count],
        }

    def load_state_dict(self, state: dict[str, list[torch.Tensor]]) -> None:
        """Restore :meth:`state_dict`; raises ``ValueError`` if it does not fit the params."""
        for name, mine in (("exp_avg", self.exp_avg), ("exp_avg_sq", self.exp_avg_sq),
                           ("step", self.step_count)):  # fmt: skip
            theirs = state[name]
            if len(theirs) != len(mine) or any(
                a.shape != b.shape for a, b in zip(theirs, mine, strict=True)
            ):
                raise ValueError(f"optimizer state {name!r} does not fit the network")
            for a, b in zip(mine, theirs, strict=True):
                a.copy_(b)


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
        self.params = list(self.online.parameters())
        self.optimizer = Adam(self.params, lr=config.lr)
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
            self.target.load_state_dict(self.online.state_dict())
        return loss

    @torch.no_grad()
    def learn(
        self, steps: int = 1, between_steps: Callable[[], None] | None = None
    ) -> float | None:
        """``steps`` gradient steps on replay batches; their mean loss (None for no step).

        The batches are drawn at once and the target network values all their next states in
        one pass: it does not change between a move's gradient steps. ``between_steps`` runs
        after each step but the last; the trainer starts envs' moves there, and may act.
        """
        if steps < 1:
            return None
        c = self.config
        batches = self.buffer.sample(c.batch_size, self.rng, steps)
        obs, action, reward, next_obs, terminated = batches
        next_q_target = self.target(next_obs)
        if not c.double_dqn:
            targets = td_target(reward, next_q_target.max(dim=2).values, terminated, c.gamma)
        losses = []
        for i in range(steps):
            if c.double_dqn:  # the online network, as it is at this step, picks a'
                xs = self.online.activations(torch.cat((obs[i], next_obs[i])))
                xs, best = [x[: c.batch_size] for x in xs], xs[-1][c.batch_size :].argmax(dim=1)
                next_q = next_q_target[i].gather(1, best.unsqueeze(1)).squeeze(1)
                target = td_target(reward[i], next_q, terminated[i], c.gamma)
            else:
                xs, target = self.online.activations(obs[i]), targets[i]
            a = action[i].unsqueeze(1)
            loss, grad = td_loss(xs[-1].gather(1, a).squeeze(1) - target, c.loss)
            grad_q = torch.zeros_like(xs[-1]).scatter_(1, a, grad.unsqueeze(1))
            self.optimizer.step(self.online.gradients(xs, grad_q))
            self.train_steps += 1
            losses.append(loss)
            if between_steps is not None and i + 1 < steps:
                between_steps()
        return float(torch.stack(losses).mean())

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
