"""Moves and wall seconds to solve the maze: both presets against Stable-Baselines3's DQN.

Every method is judged by the same rule as the trainer (``maze_mujoco.evaluation.SolvedCheck``:
the greedy move is optimal from every cell, and the greedy episode from the start on the
trained env reaches the treasure in the BFS-optimal moves) after every learning move, on the
same env, seeds and machine, one run at a time::

    python benchmarks/bench_train.py                 # 10 seeds, physical seed maze
    python benchmarks/bench_train.py --env ideal --seeds 5 --json out.json
    python benchmarks/bench_train.py --methods default,default:2,sb3   # preset:N = N envs

SB3 gets the tutorial's hyperparameters (lr 1e-3, gamma 0.99, batch 64, buffer 20,000,
learning from 1,000 moves, target sync every 500, two hidden layers of 128, one gradient step
per move); its linear epsilon reaches 0.1 at move 1,460, where the tutorial's 0.995 per
gradient step does. Needs the bench extra: ``pip install -e .[bench]``.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import sys
import time
from typing import Any

import numpy as np
import torch

from maze_mujoco.config import preset_config
from maze_mujoco.envs import make_env
from maze_mujoco.evaluation import SolvedCheck
from maze_mujoco.layout import load_layout
from maze_mujoco.trainer import train

TUTORIAL_EPS_MOVES = 1_000 + 460
"""Moves at which the tutorial's epsilon (0.995 per step after 1,000 moves) reaches 0.1."""


def run_preset(
    preset: str, env: str, layout: str, seed: int, budget: int, envs: int = 1
) -> dict[str, Any]:
    """One training run of a preset on ``envs`` envs; moves and wall seconds to solve."""
    cfg = preset_config(
        preset, env=env, layout=layout, seed=seed, max_moves=budget, progress=False,
        eval_episodes=1, envs=envs,
    )  # fmt: skip
    _, m = train(cfg)
    return {"moves": m["moves_to_solve"], "wall": m["wall_seconds_to_solve"]}


def run_sb3(
    env_name: str, layout_name: str, seed: int, budget: int, keep_going: bool = False
) -> dict[str, Any]:
    """One SB3 DQN run with the tutorial's hyperparameters on the tutorial's ``(row, col)``,
    judged by the trainer's own :class:`~maze_mujoco.evaluation.SolvedCheck` after every step:
    stopped when first solved, or with ``keep_going`` run to the budget. ``moves``/``wall``:
    when it was first solved; ``final``: whether the last weights are solved; ``share_after``:
    the share of the checks after the first solve that found it solved."""
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    layout = load_layout(layout_name)
    env = make_env(env_name, layout, 100)
    eval_env = make_env(env_name, layout, 100)
    eval_env.reset(seed=seed + 10_000)
    learning_starts = 1_000

    check = SolvedCheck(layout, eval_env, eval_env.get_wrapper_attr("observe"))

    class Solved(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.moves: int | None = None
            self.wall: float | None = None
            self.after = self.solved_after = 0
            self.final = False
            self.t0 = time.perf_counter()

        def q_fn(self, obs):
            x = torch.as_tensor(obs, dtype=torch.float32)
            with torch.no_grad():
                q = self.model.q_net(x.reshape(-1, x.shape[-1])).numpy()
            return q if x.ndim > 1 else q[0]

        def _on_step(self) -> bool:
            if self.num_timesteps <= learning_starts:
                return True
            solved = check(self.q_fn).solved
            self.final = solved
            if self.moves is not None:
                self.after += 1
                self.solved_after += solved
            elif solved:
                self.moves, self.wall = self.num_timesteps, time.perf_counter() - self.t0
            return keep_going or not solved

    model = DQN(
        "MlpPolicy",
        env,
        learning_rate=1e-3,
        buffer_size=20_000,
        learning_starts=learning_starts,
        batch_size=64,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=500,
        exploration_initial_eps=1.0,
        exploration_final_eps=0.1,
        exploration_fraction=min(1.0, TUTORIAL_EPS_MOVES / budget),
        policy_kwargs={"net_arch": [128, 128]},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    callback = Solved()
    callback.t0 = time.perf_counter()
    model.learn(total_timesteps=budget, callback=callback)
    share = callback.solved_after / callback.after if callback.after else None
    return {"moves": callback.moves, "wall": callback.wall, "final": callback.final,
            "share_after": share}  # fmt: skip


def stats(values: list[float | None]) -> dict[str, Any]:
    """Median, min and max over the solved runs, and how many solved."""
    done = [v for v in values if v is not None]
    if not done:
        return {"solved": 0, "median": None, "min": None, "max": None}
    return {
        "solved": len(done),
        "median": statistics.median(done),
        "min": min(done),
        "max": max(done),
    }


def median_ratio_interval(
    a: list[float], b: list[float], draws: int = 5_000, seed: int = 0
) -> tuple[float, float]:
    """95% bootstrap interval of ``median(a) / median(b)``: both samples redrawn with replacement.

    Moves to solve spread over a factor of ten between seeds, so a ratio of two medians needs its
    interval to say whether a difference is real.
    """
    rng = np.random.default_rng(seed)
    xa, xb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ra = np.median(rng.choice(xa, (draws, xa.size)), axis=1)
    rb = np.median(rng.choice(xb, (draws, xb.size)), axis=1)
    low, high = np.percentile(ra / rb, [2.5, 97.5])
    return float(low), float(high)


def wall_ratio(runs: list[dict[str, Any]], base: list[dict[str, Any]]) -> tuple | None:
    """Median wall to solve of ``runs`` over ``base`` and its 95% interval, over solved runs:
    ``(ratio, low, high)``, or None if either solved none."""
    a, b = ([r["wall"] for r in rs if r["wall"] is not None] for rs in (runs, base))
    if not a or not b:
        return None
    return statistics.median(a) / statistics.median(b), *median_ratio_interval(a, b)


def training_rate(env: str, layout: str, envs: int, moves: int, seed: int = 0) -> float:
    """Training moves per second over ``moves`` moves of the default preset on ``envs`` envs.

    The whole training loop (physics, gradient steps, the solved checks until solved), kept
    going to the budget so every run learns from the same number of moves.
    """
    cfg = preset_config(
        "default", env=env, layout=layout, seed=seed, max_moves=moves, keep_going=True,
        progress=False, eval_episodes=1, envs=envs,
    )  # fmt: skip
    _, m = train(cfg)
    return m["moves"] / m["wall_seconds"]


def run_method(method: str, env: str, layout: str, seed: int, budget: int) -> dict[str, Any]:
    """One run of ``method``: ``sb3``, a preset name, or ``preset:N`` for N envs."""
    if method == "sb3":
        return run_sb3(env, layout, seed, budget)
    preset, _, envs = method.partition(":")
    return run_preset(preset, env, layout, seed, budget, int(envs or 1))


def compare(
    methods: list[str], env: str, layout: str, seeds: int, budget: int, echo=print
) -> dict[str, Any]:
    """Every method on seeds ``0..seeds-1``, interleaved; the runs and their summary."""
    torch.set_num_threads(1)  # the trainer's default; the same for SB3
    results: dict[str, list[dict[str, Any]]] = {m: [] for m in methods}
    for seed in range(seeds):
        for method in methods:
            r = run_method(method, env, layout, seed, budget)
            results[method].append(r)
            echo(f"seed {seed} {method:10s} moves {r['moves']} wall {r['wall']}")
    summary = {
        m: {"moves": stats([r["moves"] for r in rs]), "wall": stats([r["wall"] for r in rs])}
        for m, rs in results.items()
    }
    return {"runs": results, "summary": summary}


def main(argv: list[str] | None = None) -> int:
    """Run every method over the seeds and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10)")
    parser.add_argument("--env", choices=("physical", "ideal"), default="physical")
    parser.add_argument("--layout", default="seed")
    parser.add_argument("--budget", type=int, default=10_000, help="moves per run")
    parser.add_argument(
        "--methods",
        default="default,seed,sb3",
        help="comma-separated: default, seed, sb3; preset:N trains on N envs (default:2)",
    )
    parser.add_argument("--json", help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    methods = args.methods.split(",")
    echo = functools.partial(print, flush=True)
    result = compare(methods, args.env, args.layout, args.seeds, args.budget, echo)
    summary = result["summary"]
    print(f"\n{args.env} {args.layout!r} maze, {args.seeds} seeds, budget {args.budget} moves")
    print(f"{'method':10s} {'solved':>7s} {'moves med/min/max':>22s} {'wall s med/min/max':>24s}")
    for m, s in summary.items():
        mv, wl = s["moves"], s["wall"]
        moves = f"{mv['median']}/{mv['min']}/{mv['max']}"
        wall = (
            "-" if wl["median"] is None else f"{wl['median']:.2f}/{wl['min']:.2f}/{wl['max']:.2f}"
        )
        print(f"{m:10s} {mv['solved']:>4d}/{args.seeds:<2d} {moves:>22s} {wall:>24s}")
    if "sb3" in summary and summary["sb3"]["wall"]["median"]:
        for m in methods:
            if m != "sb3" and summary[m]["wall"]["median"]:
                ratio = summary[m]["wall"]["median"] / summary["sb3"]["wall"]["median"]
                print(f"median wall to solve, {m} / sb3: {ratio:.2f}")
    for m in methods:  # preset:N against the same preset on one env
        base = m.partition(":")[0]
        if m != base and base in result["runs"]:
            found = wall_ratio(result["runs"][m], result["runs"][base])
            if found:
                print(f"median wall to solve, {m} / {base}: {found[0]:.2f} "
                      f"(95% {found[1]:.2f}-{found[2]:.2f})")  # fmt: skip
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"args": vars(args), **result}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
