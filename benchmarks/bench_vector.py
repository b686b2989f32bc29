"""Moves per second of pure env stepping with 1 and N grid envs, measured in the same run.

The trainer's own env pool (``maze_mujoco.vector.EnvPool``): one env steps in this process,
N step in N worker processes, each on its own clock (a finished move gets its next action at
once, whatever the other envs are doing). Random moves from random free cells, no learner, so
the ratio is how the physics scales over the cores; rounds alternate so drift in machine load
hits every side alike, and the median round is reported. Two references, measured alongside:
the bare ``mj_step`` steps per second of 1 and N processes stepping at once on this machine,
and the lockstep ceiling (what a vector env that waits for its slowest move could reach at
best; :func:`lockstep_ceiling`).

    python benchmarks/bench_vector.py [--envs 1,2] [--moves 600] [--rounds 3] [--env physical]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import time

import mujoco
import numpy as np

from maze_mujoco.envs import ENV_IDS
from maze_mujoco.grid import make_grid_env
from maze_mujoco.layout import load_layout
from maze_mujoco.vector import make_env_pool


def pool_moves(env: str, layout: str, n: int, moves: int, seed: int = 0) -> tuple[float, list]:
    """Moves per second of ``moves`` random moves on ``n`` envs, and the one-env move times."""
    pool = make_env_pool(ENV_IDS[env], load_layout(layout), 100, n, random_start=True)
    rng = np.random.default_rng(seed)
    for i, obs in enumerate(pool.reset(seed=seed)):
        pool.send(i, obs, int(rng.integers(4)))
    pool.wait()  # warm up: the first moves touch every page
    pool.drain()
    for i in range(n):
        pool.send(i, np.zeros(2), int(rng.integers(4)))
    done, times, t0 = 0, [], time.perf_counter()
    last = t0
    while done < moves:
        for move in pool.wait():
            done += 1
            now = time.perf_counter()
            times.append(now - last)
            last = now
            pool.send(move.env, move.following, int(rng.integers(4)))
    elapsed = time.perf_counter() - t0
    pool.close()
    return done / elapsed, times


def lockstep_ceiling(times: np.ndarray, n: int = 2) -> float:
    """The most ``n`` envs stepped in lockstep could gain over one, from one env's move times.

    A lockstep vector step waits for its slowest env, so even with free cores and no overhead
    a step of ``n`` moves takes the longest of ``n`` moves: ``n * mean / mean(max of n)``.
    """
    times = np.asarray(times)
    groups = times[: len(times) // n * n].reshape(-1, n)
    return float(n * groups.mean() / groups.max(axis=1).mean())


def measure(
    env: str = "physical",
    layout: str = "seed",
    envs: tuple[int, ...] = (1, 2),
    moves: int = 600,
    rounds: int = 3,
) -> dict:
    """Median moves per second for each count in ``envs``, over interleaved rounds.

    Key ``"ceiling"``: :func:`lockstep_ceiling` for ``max(envs)`` from the one-env move times.
    """
    runs: dict[int, list[float]] = {n: [] for n in envs}
    single: list[float] = []
    for r in range(rounds):
        for n in envs:
            rate, times = pool_moves(env, layout, n, moves, seed=r)
            runs[n].append(rate)
            if n == 1:
                single.extend(times)
    result: dict = {n: statistics.median(v) for n, v in runs.items()}
    if single:
        result["ceiling"] = lockstep_ceiling(np.array(single), max(envs))
    return result


def _bare_steps(layout: str, seconds: float, start, out) -> None:
    env = make_grid_env(layout)
    model, data = env.base.model, env.base.data
    env.reset(seed=0)
    start.wait()
    steps, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        mujoco.mj_step(model, data, 100)
        steps += 100
    out.put(steps / elapsed)


def bare_scaling(
    layout: str = "seed", seconds: float = 2.0, counts: tuple[int, ...] = (1, 2)
) -> dict[int, float]:
    """Total bare ``mj_step`` steps/s of 1 and N processes at once: what the cores allow now."""
    ctx = mp.get_context("fork")
    total = {}
    for n in counts:
        start, out = ctx.Barrier(n), ctx.Queue()
        procs = [ctx.Process(target=_bare_steps, args=(layout, seconds, start, out))
                 for _ in range(n)]  # fmt: skip
        for proc in procs:
            proc.start()
        total[n] = sum(out.get() for _ in procs)
        for proc in procs:
            proc.join()
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", default="1,2", help="comma-separated env counts")
    parser.add_argument("--moves", type=int, default=600, help="moves per count and round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--env", choices=tuple(ENV_IDS), default="physical")
    parser.add_argument("--layout", default="seed")
    args = parser.parse_args()
    counts = tuple(int(x) for x in args.envs.split(","))
    result = measure(args.env, args.layout, counts, args.moves, args.rounds)
    bare = bare_scaling(args.layout, counts=counts)
    ceiling = result.pop("ceiling", None)
    for n, mps in result.items():
        print(
            f"{n} envs  {mps:7.1f} moves/s  x{mps / result[counts[0]]:.2f} of {counts[0]}   "
            f"(bare mj_step, {n} processes: x{bare[n] / bare[counts[0]]:.2f})"
        )
    if ceiling is not None:
        print(f"lockstep ceiling for {max(counts)} envs (waiting for the slowest): x{ceiling:.2f}")


if __name__ == "__main__":
    main()
