"""The trainer's configuration: one typed dataclass whose field docstrings are ``--help``.

:class:`TrainConfig` extends the agent's hyperparameters (:class:`~maze_mujoco.agent.AgentConfig`)
with the run's settings; :data:`PRESETS` are named sets of overrides; :func:`validate_config`
refuses settings that cannot train, with the flag's name, before anything is built.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, field
from typing import Any

from maze_mujoco.agent import LOSSES, AgentConfig
from maze_mujoco.envs import ENV_IDS
from maze_mujoco.layout import MAX_EPISODE_MOVES
from maze_mujoco.networks import NETWORKS
from maze_mujoco.observations import OBSERVATIONS


@dataclass
class TrainConfig(AgentConfig):
    """Train the DQN to cross a treasure maze; writes a run folder (see --out).

    Presets: --preset default (the fields' defaults below) learns a policy that is optimal
    from every cell and stays so: one-hot cells, gamma 0.9, random exploration, Double DQN,
    4 gradient steps per move, and a moving average of the weights to act with. --preset seed
    is the tutorial exactly: its normalised (row, col) input and its hyperparameters (one
    gradient step per move from 1,000 stored moves, sync every 500 moves, epsilon 1.0 -> 0.1
    by 0.995 per gradient step, gamma 0.99, no Double DQN, start on S). Flags given on the
    command line override the preset.
    """

    preset: str = field(default="default", metadata={"choices": ("default", "seed")})
    """Hyperparameter preset: default (tuned for the physical sim) or seed (the tutorial's)."""
    env: str = field(default="physical", metadata={"choices": tuple(ENV_IDS)})
    """Env to train on: physical (MuJoCo robot behind grid moves) or ideal (the pure grid)."""
    layout: str = "seed"
    """Maze: a layout name, a text map or the path of a text file."""
    obs: str = field(default="onehot", metadata={"choices": OBSERVATIONS})
    """What the agent sees of its cell: onehot (one input per cell), twohot (one per row and
    one per column) or xy (the tutorial's normalised (row, col))."""
    seed: int = 0
    """Seed for the network weights, exploration, replay sampling and the env."""
    max_moves: int = 30_000
    """Budget of training moves."""
    max_episode_moves: int = MAX_EPISODE_MOVES
    """Moves before an episode is truncated (a time-out, bootstrapped, not terminal)."""
    keep_going: bool = False
    """Keep training to --max-moves after the maze is solved instead of stopping there (the
    checks go on: metrics.json says whether it stayed solved, best.pt keeps the best weights)."""
    random_start: bool = True
    """Start each training episode on a random free cell (evaluation always starts on S)."""
    eval_episodes: int = 3
    """Greedy episodes from the start in the final evaluation."""
    out: str | None = None
    """Run folder; default runs/<date>-<time>-seed<seed>. An existing non-empty folder is an
    error unless --overwrite or --resume."""
    overwrite: bool = False
    """Allow --out to name an existing non-empty folder, replacing its run files."""
    resume: str | None = None
    """Continue the run in this folder from its checkpoint (flags given override its config)."""
    checkpoint_every: int = 5_000
    """Moves between checkpoints (one is also written at the end and on Ctrl-C)."""
    progress: bool = True
    """Show a progress bar and print the policy map at the end."""
    video: bool = True
    """Write episode.mp4, a video of the final greedy episode on the physical robot."""
    record: bool = True
    """Write episode.rrd (Rerun recording of the final greedy episode) and training.rrd."""
    torch_threads: int = 1
    """CPU threads for torch: one is fastest for this small network, and deterministic."""
    envs: int = 1
    """Envs collecting moves: 1 runs in this process; N > 1 run in N worker processes that
    simulate while the learner trains. Every env's move counts as a move (the budget, the
    gradient steps per move and the target sync all count them)."""

    # The default preset: optimal from every cell and staying so, measured over 40 seeds on
    # the ideal env (same transitions as the physical one); see the README's Training section.
    gamma: float = 0.9
    """Discount factor: 0.9 widens the gaps between a cell's best move and the others (the
    optimal policy is the same shortest path as at the tutorial's 0.99)."""
    lr: float = 3e-3
    """Adam learning rate."""
    learning_starts: int = 100
    """Stored moves before the first gradient step."""
    gradient_steps: int = 4
    """Gradient steps after every move once learning has started."""
    target_sync_every: int = 20
    """Moves between updates of the target network from the online one."""
    double_dqn: bool = True
    """Double DQN: the online network picks the next action, the target network values it."""
    epsilon_end: float = 1.0
    """Floor of the exploration rate: 1 explores uniformly at random throughout. Q-learning
    learns the greedy policy from any behaviour, and random moves try every move of every
    cell, which the all-cells criterion needs; the greedy policy is what is evaluated."""
    policy_average: float | None = 0.01
    """Act greedily with a moving average of the online network's weights (Polyak-Ruppert
    averaging), this weight given to the online network after every gradient step: Adam never
    stops stepping, and the average cancels that jitter (None: act with the online network,
    the tutorial's)."""
    loss: str = field(default="mse", metadata={"choices": LOSSES})
    """TD loss: mse (the tutorial's) or huber."""
    network: str = field(default="auto", metadata={"choices": NETWORKS})
    """Q-network: mlp (vector observations), cnn (a grid of channels) or auto (by the
    observation's shape)."""


PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    # The tutorial's hyperparameters are AgentConfig's defaults; it always started on S.
    "seed": {**asdict(AgentConfig()), "random_start": False, "obs": "xy"},
}
"""Field overrides per preset, applied to TrainConfig's defaults."""


def preset_config(name: str, **overrides: Any) -> TrainConfig:
    """The config of preset ``name`` with ``overrides`` applied on top."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
    return dataclasses.replace(TrainConfig(), **{**PRESETS[name], **overrides, "preset": name})


def validate_config(cfg: TrainConfig) -> None:
    """Raise ``ValueError`` for settings that cannot train."""
    positive = (
        "hidden_size", "batch_size", "buffer_size", "target_sync_every", "max_moves",
        "max_episode_moves", "eval_episodes", "checkpoint_every", "torch_threads", "envs",
    )  # fmt: skip
    for name in positive:
        if getattr(cfg, name) < 1:
            flag = "--" + name.replace("_", "-")
            raise ValueError(f"{flag} must be at least 1, got {getattr(cfg, name)}")
    if cfg.gradient_steps < 0 or cfg.learning_starts < 0:
        raise ValueError("--gradient-steps and --learning-starts must not be negative")
    if not 0.0 <= cfg.epsilon_end <= cfg.epsilon_start <= 1.0:
        raise ValueError("epsilon must satisfy 0 <= --epsilon-end <= --epsilon-start <= 1")
    if not 0.0 < cfg.epsilon_decay <= 1.0:
        raise ValueError(f"--epsilon-decay must be in (0, 1], got {cfg.epsilon_decay}")
    if not 0.0 <= cfg.gamma <= 1.0:
        raise ValueError(f"--gamma must be in [0, 1], got {cfg.gamma}")
    if not 0.0 < cfg.lr < math.inf:
        raise ValueError(f"--lr must be a positive number, got {cfg.lr}")
    if not 0.0 < cfg.target_tau <= 1.0:
        raise ValueError(f"--target-tau must be in (0, 1], got {cfg.target_tau}")
    if cfg.policy_average is not None and not 0.0 < cfg.policy_average <= 1.0:
        raise ValueError(f"--policy-average must be in (0, 1], got {cfg.policy_average}")
    if cfg.max_grad_norm is not None and not 0.0 < cfg.max_grad_norm < math.inf:
        raise ValueError(f"--max-grad-norm must be a positive number, got {cfg.max_grad_norm}")


def config_from_dict(values: dict[str, Any]) -> TrainConfig:
    """A TrainConfig from a saved dict (``config.json``, a checkpoint), ignoring fields this
    version does not know."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    values = {"obs": "xy", **values}  # configs from before the obs option all saw (row, col)
    return TrainConfig(**{k: v for k, v in values.items() if k in known})
