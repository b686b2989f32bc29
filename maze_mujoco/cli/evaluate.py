"""``maze-mujoco evaluate CHECKPOINT``: print the evaluation and the policy map."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field

from maze_mujoco.cli.args import config_from_args, config_parser
from maze_mujoco.envs import ENV_IDS, make_env
from maze_mujoco.evaluation import evaluate, summary
from maze_mujoco.policy import WeightsChoice, load_policy


@dataclass
class EvaluateConfig(WeightsChoice):
    """Evaluate a checkpoint's greedy policy and print it as arrows over the maze."""

    env: str | None = field(default=None, metadata={"choices": tuple(ENV_IDS)})
    """Env to evaluate on: physical or ideal (default: the env it was trained on)."""
    episodes: int = 3
    """Greedy episodes from the start."""
    json: bool = False
    """Print the evaluation as JSON instead of text."""


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """Evaluate; one ``PROG: error:`` line and status 2 on bad input."""
    prog = prog or "maze-mujoco evaluate"
    parser = config_parser(EvaluateConfig, prog)
    parser.add_argument("checkpoint", help="a checkpoint.pt file or a run folder holding one")
    ns = parser.parse_args(argv)
    cfg = config_from_args(EvaluateConfig, ns)
    try:
        policy = load_policy(ns.checkpoint, cfg.weights)
        if cfg.episodes < 1:
            raise ValueError(f"--episodes must be at least 1, got {cfg.episodes}")
        env_name = cfg.env or policy.config.env
        limit = policy.config.max_episode_moves
        obs = policy.config.obs
        env = make_env(env_name, policy.layout, limit, obs)
        ideal = env if env_name == "ideal" else make_env("ideal", policy.layout, limit, obs)
    except ValueError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    env.reset(seed=policy.config.seed)
    result = evaluate(policy, policy.layout, env, env_name, ideal, cfg.episodes)
    if cfg.json:
        print(json.dumps({"checkpoint": policy.source, **result}, indent=2))
    else:
        print(f"{policy.source}:")
        print(summary({"eval": result}, policy.layout, policy.arrows()))
    return 0
