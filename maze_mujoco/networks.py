"""Q-networks built from the env's spaces, as Stable-Baselines3's policy aliases pick one.

:func:`network_spec` reads an ``observation_space`` and ``action_space`` and says which network
fits and with what shapes; :func:`build_network` builds it from that spec. The spec is plain
data (a kind and numbers), so a checkpoint stores it and a policy is rebuilt from it alone:

- ``mlp``: a vector observation (any ``Box`` of rank 1, or a rank >= 2 one flattened): two
  hidden layers with ReLU, the tutorial's network;
- ``cnn``: an image-like ``Box`` of shape ``(channels, rows, cols)``: 3x3 convolutions, enough
  of them that the receptive field covers the whole grid, then a linear head.

Both take one observation or any batch of them and return Q-values of the same leading shape.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from gymnasium import spaces
from torch import nn

NETWORKS = ("auto", "mlp", "cnn")
"""Network kinds: ``auto`` picks ``cnn`` for a rank-3 observation and ``mlp`` otherwise."""

CNN_CHANNELS = 32
"""Feature maps of each convolution."""


def network_spec(
    observation_space: spaces.Space,
    action_space: spaces.Space,
    kind: str = "auto",
    hidden_size: int = 128,
) -> dict[str, Any]:
    """The network for these spaces: ``{"kind", "obs_shape", "n_actions", "hidden_size"}``.

    Raises ``ValueError`` for spaces no network here fits (a non-``Box`` observation, a
    non-``Discrete`` action, a ``cnn`` asked for a vector).
    """
    if not isinstance(observation_space, spaces.Box):
        raise ValueError(f"a Q-network needs a Box observation space, got {observation_space}")
    if not isinstance(action_space, spaces.Discrete):
        raise ValueError(f"a Q-network needs a Discrete action space, got {action_space}")
    if kind not in NETWORKS:
        raise ValueError(f"network must be one of {', '.join(NETWORKS)}, got {kind!r}")
    shape = tuple(int(n) for n in observation_space.shape)
    if kind == "auto":
        kind = "cnn" if len(shape) == 3 else "mlp"
    if kind == "cnn" and len(shape) != 3:
        raise ValueError(f"the cnn network needs a (channels, rows, cols) observation, got {shape}")
    if hidden_size < 1:
        raise ValueError(f"hidden_size must be at least 1, got {hidden_size}")
    return {
        "kind": kind,
        "obs_shape": list(shape),
        "n_actions": int(action_space.n),
        "hidden_size": int(hidden_size),
    }


class QNetwork(nn.Module):
    """Q-values for one observation ``obs_shape`` or a batch ``(..., *obs_shape)``."""

    def __init__(self, spec: dict[str, Any], body: nn.Module):
        super().__init__()
        self.spec = spec
        self.obs_shape = tuple(spec["obs_shape"])
        self.n_actions = int(spec["n_actions"])
        self.layers = body

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        lead = obs.shape[: obs.ndim - len(self.obs_shape)]
        q = self.layers(obs.reshape(-1, *self.obs_shape))
        return q.reshape(*lead, self.n_actions)


def mlp_body(spec: dict[str, Any]) -> nn.Sequential:
    """Flattened observation -> hidden -> ReLU -> hidden -> ReLU -> one Q per action."""
    n_in, hidden = math.prod(spec["obs_shape"]), spec["hidden_size"]
    layers: list[nn.Module] = [
        nn.Linear(n_in, hidden),
        nn.ReLU(),
        nn.Linear(hidden, hidden),
        nn.ReLU(),
        nn.Linear(hidden, spec["n_actions"]),
    ]
    if len(spec["obs_shape"]) != 1:
        layers.insert(0, nn.Flatten())
    return nn.Sequential(*layers)


def cnn_layers(rows: int, cols: int) -> int:
    """3x3 convolutions whose receptive field (``1 + 2 n`` cells) spans the whole grid."""
    return max(1, math.ceil((max(rows, cols) - 1) / 2))


def cnn_body(spec: dict[str, Any]) -> nn.Sequential:
    """Same-size 3x3 convolutions with ReLU over the grid, then a two-layer head."""
    channels, rows, cols = spec["obs_shape"]
    layers: list[nn.Module] = []
    width = channels
    for _ in range(cnn_layers(rows, cols)):
        layers += [nn.Conv2d(width, CNN_CHANNELS, 3, padding=1), nn.ReLU()]
        width = CNN_CHANNELS
    layers += [
        nn.Flatten(),
        nn.Linear(width * rows * cols, spec["hidden_size"]),
        nn.ReLU(),
        nn.Linear(spec["hidden_size"], spec["n_actions"]),
    ]
    return nn.Sequential(*layers)


BODIES = {"mlp": mlp_body, "cnn": cnn_body}


def build_network(spec: dict[str, Any]) -> QNetwork:
    """The network a :func:`network_spec` describes, freshly initialised."""
    kind = spec.get("kind")
    if kind not in BODIES:
        raise ValueError(f"unknown network kind {kind!r}; this version builds {', '.join(BODIES)}")
    return QNetwork(spec, BODIES[kind](spec))
