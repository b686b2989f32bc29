"""Solved from every cell, and staying solved: moves to solve over many seeds, and stability.

    python benchmarks/bench_solve.py                      # 40 seeds each: the full table
    python benchmarks/bench_solve.py --seeds 8 --stability-seeds 4 --sb3-seeds 1   # a quick look
    python benchmarks/bench_solve.py --json out.json

Every run is ``maze_mujoco.trainer.train`` with the default preset (one env, one torch
thread) judged by the trainer's own rule (``SolvedCheck``: the greedy move optimal from every
free cell, and the greedy episode from S optimal on the trained env):

- **to solve**: moves and wall seconds to first solved on each layout (physical env by
  default), median, p90 and max over the seeds, and the share solved within ``--budget``;
- **stability**: ``--keep-going`` to ``--stability-moves`` on the ideal env; the share of
  seeds whose *final* weights are still solved, and the mean share of the checks after the
  first solve that found it solved;
- **the tutorial** (``--preset seed``) under the same rule, and Stable-Baselines3's DQN with
  the tutorial's hyperparameters on the tutorial's ``(row, col)``, kept going to the budget.

Each group runs as a sweep (``maze_mujoco.sweep``) on a local Ray with ``--jobs`` CPUs
(default: this machine's cores), so wall seconds are those of a run sharing the machine with
``jobs - 1`` others; moves do not depend on it. Each sweep's wall time is printed against the
serial sum of its trials' own wall times. SB3 runs in this process, after the sweeps.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def sb3_run(seed: int, budget: int) -> dict[str, Any]:
    """One SB3 DQN run with the tutorial's hyperparameters, kept going to the budget."""
    import torch
    from bench_train import run_sb3

    torch.set_num_threads(1)
    r = run_sb3("ideal", "seed", seed, budget, keep_going=True)
    return {"seed": seed, "moves": r["moves"], "wall": r["wall"], "final": r["final"],
            "share_after": r["share_after"]}  # fmt: skip


def sweep_group(
    name: str,
    preset: str,
    env: str,
    layout: str,
    seeds: list[int],
    fields: dict[str, Any],
    root: Path,
) -> tuple[list[dict[str, Any]], float]:
    """One group of trials as a sweep on the running Ray; its runs and the sweep's wall s."""
    from maze_mujoco.sweep import plan, run_sweep

    sweep = plan(seeds, [layout], {k: [v] for k, v in fields.items()}, preset=preset, env=env)
    out = root / name.replace(" ", "-")
    result = run_sweep(sweep, out, echo=lambda line: print(f"{name}: {line}", file=sys.stderr))
    runs = []
    for trial in sweep.trials:
        m = json.loads((out / "runs" / trial.name / "metrics.json").read_text())
        runs.append({
            "seed": trial.seed, "moves": m["first_solved_at_move"],
            "wall": m["wall_seconds_to_solve"], "final": m["solved"],
            "share_after": m["solved_share_after_first"], "own_wall": m["wall_seconds"],
        })  # fmt: skip
    return runs, result.wall_seconds


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``FIELD=VALUE`` pairs as typed config fields, by the sweep's own grid parser (a bad
    name or value exits with one line)."""
    from maze_mujoco.sweep import parse_grid

    try:
        grid = parse_grid(items)
    except ValueError as err:
        raise SystemExit(f"bench_solve.py: error: {str(err).replace('--grid', '--set')}") from None
    return {key: values[-1] for key, values in grid.items()}


def spread(values: list[float | None]) -> dict[str, Any]:
    """Solved count, median, p90 and max over the runs that solved."""
    done = sorted(v for v in values if v is not None)
    if not done:
        return {"solved": 0, "median": None, "p90": None, "max": None}
    return {
        "solved": len(done),
        "median": statistics.median(done),
        "p90": float(np.percentile(done, 90)),
        "max": max(done),
    }


def fmt(x: float | None, digits: int = 0) -> str:
    return "-" if x is None else f"{x:,.{digits}f}"


def main(argv: list[str] | None = None) -> int:
    """Run the groups, print the table (and write the runs as JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", default="seed,maze7,maze9", help="comma-separated")
    parser.add_argument("--env", choices=("physical", "ideal"), default="physical")
    parser.add_argument("--seeds", type=int, default=40, help="seeds 0..N-1 per layout")
    parser.add_argument("--budget", type=int, default=30_000, help="moves per run")
    parser.add_argument("--stability-seeds", type=int, default=40)
    parser.add_argument("--stability-moves", type=int, default=10_000)
    parser.add_argument("--tutorial-seeds", type=int, default=10)
    parser.add_argument("--sb3-seeds", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--json", help="also write every run to this JSON file")
    parser.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE",
        help="override a field of the default preset (repeatable), e.g. --set gamma=0.95",
    )  # fmt: skip
    args = parser.parse_args(argv)
    overrides = parse_overrides(args.set)
    layouts = args.layouts.split(",")
    import ray

    ray.init(num_cpus=args.jobs, include_dashboard=False, logging_level="ERROR")
    start = time.perf_counter()
    results: dict[str, list[dict[str, Any]]] = {}
    sweep_wall: dict[str, float] = {}
    quick = {"eval_episodes": 1}
    groups = [
        (
            f"solve {layout}",
            "default",
            args.env,
            layout,
            args.seeds,
            {**overrides, **quick, "max_moves": args.budget},
        )
        for layout in layouts
    ]
    groups += [("stability seed", "default", "ideal", "seed", args.stability_seeds,
                {**overrides, **quick, "max_moves": args.stability_moves, "keep_going": True}),
               ("tutorial seed", "seed", "ideal", "seed", args.tutorial_seeds,
                {**quick, "max_moves": args.budget})]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for name, preset, env, layout, n, fields in groups:
            if n:
                results[name], sweep_wall[name] = sweep_group(
                    name, preset, env, layout, list(range(n)), fields, Path(tmp)
                )
    ray.shutdown()
    results["sb3 seed"] = [sb3_run(s, args.budget) for s in range(args.sb3_seeds)]
    elapsed = time.perf_counter() - start

    print(f"\n{args.jobs} trials at once on a local Ray, {elapsed:.0f} s in all; budget "
          f"{args.budget:,} moves\n")  # fmt: skip
    for name, wall in sweep_wall.items():
        own = sum(r["own_wall"] for r in results[name])
        print(f"- sweep `{name}`: {wall:.0f} s of wall time for {own:.0f} s of its trials' own "
              f"wall time one after another ({own / wall:.2f}x)")  # fmt: skip
    print()
    print(
        "| group | env | solved | moves to solve (median / p90 / max) | max / median "
        "| wall s (median / p90 / max) |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    seed_median = None
    for layout in layouts:
        runs = results.get(f"solve {layout}")
        if not runs:
            continue
        mv, wl = spread([r["moves"] for r in runs]), spread([r["wall"] for r in runs])
        seed_median = mv["median"] if layout == "seed" else seed_median
        worst = "-" if not mv["median"] else f"{mv['max'] / mv['median']:.2f}"
        versus = ""
        if layout != "seed" and seed_median and mv["median"]:
            versus = f" ({mv['median'] / seed_median:.2f} x seed's median)"
        print(f"| default on `{layout}`{versus} | {args.env} | {mv['solved']}/{len(runs)} | "
              f"{fmt(mv['median'])} / {fmt(mv['p90'])} / {fmt(mv['max'])} | {worst} | "
              f"{fmt(wl['median'], 2)} / {fmt(wl['p90'], 2)} / {fmt(wl['max'], 2)} |")  # fmt: skip
    for name, label in (("tutorial seed", "`--preset seed` on `seed`"),
                        ("sb3 seed", "SB3 DQN, tutorial's, on `seed`")):  # fmt: skip
        runs = results.get(name)
        if runs:
            mv = spread([r["moves"] for r in runs])
            print(f"| {label} | ideal | {mv['solved']}/{len(runs)} | {fmt(mv['median'])} / "
                  f"{fmt(mv['p90'])} / {fmt(mv['max'])} | | |")  # fmt: skip
    print()
    for name, label in (("stability seed", f"default, kept going to {args.stability_moves:,}"),
                        ("sb3 seed", f"SB3 DQN, kept going to {args.budget:,}")):  # fmt: skip
        runs = results.get(name)
        if not runs:
            continue
        final = sum(bool(r["final"]) for r in runs)
        shares = [r["share_after"] for r in runs if r["share_after"] is not None]
        share = f"{statistics.mean(shares):.3f} (min {min(shares):.3f})" if shares else "-"
        mv = spread([r["moves"] for r in runs])
        print(f"stability, {label} on `seed` (ideal): first solved {mv['solved']}/{len(runs)} "
              f"(moves median {fmt(mv['median'])}, max {fmt(mv['max'])}); final weights solved "
              f"{final}/{len(runs)}; share of checks after the first solve still solved: "
              f"{share}")  # fmt: skip
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"args": vars(args), "elapsed": elapsed, "runs": results}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    raise SystemExit(main())
