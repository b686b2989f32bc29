"""The benchmark suite: every figure against a baseline measured in the same run, one table.

    python benchmarks/run.py           # quick: a few minutes on 2 cores
    python benchmarks/run.py --full    # longer runs and 80 training seeds
    python benchmarks/run.py --out FILE

Runs, in this order, each module's ``measure``/``compare``: the physics share of a move
(``bench_env``), pure env stepping with 1 and 2 envs against two bare ``mj_step`` processes
(``bench_vector``), moves and wall seconds to solve the physical ``seed`` maze against SB3's
DQN (``bench_train``), then the video recorder (``bench_video``) and Rerun (``bench_recording``)
overheads. The spread of moves to solve over 40 seeds on three layouts, and stability, are
``bench_solve.py``'s (about 45 minutes on 2 cores). Whatever renders runs last, after every
forked worker has come and gone. Prints one markdown table, with the machine and its load,
and writes it to ``benchmarks/RESULTS.md``.
Needs the bench extra (``pip install -e .[bench]``) for the SB3 rows.
"""

from __future__ import annotations

import maze_mujoco  # noqa: F401  (first: without a display it sets MUJOCO_GL=egl for mujoco)

# isort: split
import argparse
import os
import platform
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import bench_env
import bench_recording
import bench_train
import bench_vector
import bench_video
import gymnasium
import mujoco
import torch

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"
QUICK = {
    "moves": 1_000,
    "vector_moves": 600,
    "rounds": 3,
    "train_moves": 600,
    "seeds": 5,
    "sb3_seeds": 3,
    "repeats": 3,
}
FULL = {
    "moves": 4_000,
    "vector_moves": 2_000,
    "rounds": 5,
    "train_moves": 1_500,
    "seeds": 80,
    "sb3_seeds": 10,
    "repeats": 5,
}
"""Sizes. ``seeds`` trains the default preset on 1 and on 2 envs: moves to solve spread over a
factor of ten between seeds: with 40, the interval of the 2-vs-1 ratio moved by 0.2 from one
set of seeds to the next, so the full suite takes 80; SB3 gets ``sb3_seeds``."""
BUDGET = 10_000
"""Moves per training run before it counts as not solved."""


def cpu_name() -> str:
    """The CPU's model name, as the kernel reports it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    """One line naming the machine and the software the figures belong to."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (
        f"{cpu_name()}, {cores} cores, {platform.system()}; Python {platform.python_version()}, "
        f"MuJoCo {mujoco.__version__}, torch {torch.__version__}, Gymnasium "
        f"{gymnasium.__version__}"
    )


def load() -> str:
    """The 1-minute load average: other work on the machine skews every speed figure."""
    return f"{os.getloadavg()[0]:.2f}" if hasattr(os, "getloadavg") else "n/a"


def cpu_times() -> list[int] | None:
    """The machine's CPU time counters (``/proc/stat``), for :func:`steal`; None off Linux."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            return [int(x) for x in f.readline().split()[1:]]
    except OSError:
        return None


def steal(before: list[int] | None, after: list[int] | None) -> str:
    """The share of CPU time the hypervisor gave to other guests between two ``cpu_times``:
    on a shared VM, the noise in every wall-clock figure."""
    if before is None or after is None or len(before) < 8:
        return "n/a"
    delta = [b - a for a, b in zip(before, after, strict=True)]
    return f"{100 * delta[7] / max(1, sum(delta[:8])):.1f}%"


def fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or not b else a / b


def run(full: bool, echo=print) -> str:
    """Run the suite; returns the markdown (table and notes)."""
    p = FULL if full else QUICK
    rows: list[tuple[str, str, str, str, str]] = []
    loads = [load()]
    counters = cpu_times()
    started = time.perf_counter()

    echo("physics: random moves against a bare mj_step replay ...")
    phys = bench_env.measure("seed", p["moves"], seed=0)
    rows.append((
        "physics steps/s during moves (physical `seed`)",
        f"{phys['steps_per_s']:,.0f}",
        f"bare `mj_step` replay {phys['raw_steps_per_s']:,.0f}",
        fmt(phys["physics_ratio"], ".3f"),
        ">= 0.9",
    ))  # fmt: skip
    rows.append((
        "sim time per move, mean / max",
        f"{phys['sim_s_per_move_mean']:.2f} s / {phys['sim_s_per_move_max']:.2f} s",
        f"wall {1 / phys['moves_per_s'] * 1e3:.1f} ms per move",
        f"{phys['sim_s_per_move_mean'] * phys['moves_per_s']:.0f}x real time",
        "",
    ))  # fmt: skip

    echo("vector: two bare mj_step processes, then 1 and 2 envs ...")
    bare = bench_vector.bare_scaling(seconds=2.0 if not full else 5.0)
    vec = bench_vector.measure("physical", "seed", (1, 2), p["vector_moves"], p["rounds"])
    scaling = vec[2] / vec[1]
    rows.append((
        "bare `mj_step`, 2 processes vs 1 (what the machine allows now)",
        f"{bare[2]:,.0f} steps/s",
        f"{bare[1]:,.0f} steps/s",
        fmt(bare[2] / bare[1]),
        "",
    ))  # fmt: skip
    rows.append((
        "moves/s, 2 envs (worker processes) vs 1 (in process)",
        f"{vec[2]:.0f}",
        f"{vec[1]:.0f}",
        fmt(scaling),
        ">= 1.7",
    ))  # fmt: skip
    rows.append((
        "lockstep ceiling for 2 envs (a vector env that waits for the slower move)",
        fmt(vec["ceiling"]),
        "1-env move times, same run",
        fmt(scaling / vec["ceiling"]),
        "",
    ))  # fmt: skip

    echo(f"training rate: {p['train_moves']} moves with learning on 1 and 2 envs ...")
    rates: dict[int, list[float]] = {1: [], 2: []}
    for r in range(p["rounds"]):
        for n in (1, 2):
            rates[n].append(bench_train.training_rate("physical", "seed", n, p["train_moves"], r))
    rate1, rate2 = statistics.median(rates[1]), statistics.median(rates[2])
    rows.append((
        "training moves/s (physics + 4 gradient steps per move), 2 envs vs 1",
        f"{rate2:.0f}",
        f"{rate1:.0f}",
        fmt(rate2 / rate1),
        "",
    ))  # fmt: skip

    echo(f"training: default preset on 1 and 2 envs, {p['seeds']} seeds; SB3, "
         f"{p['sb3_seeds']} ...")  # fmt: skip
    runs = bench_train.compare(["default", "default:2"], "physical", "seed", p["seeds"], BUDGET,
                               echo)["runs"]  # fmt: skip
    runs |= bench_train.compare(["sb3"], "physical", "seed", p["sb3_seeds"], BUDGET, echo)["runs"]
    train = {m: {k: bench_train.stats([r[k] for r in rs]) for k in ("moves", "wall")}
             for m, rs in runs.items()}  # fmt: skip
    sb3_moves, sb3_wall = train["sb3"]["moves"]["median"], train["sb3"]["wall"]["median"]
    sb3_solved = f"{train['sb3']['moves']['solved']}/{p['sb3_seeds']}"
    for method, label in (("default", "1 env"), ("default:2", "2 envs")):
        s = train[method]
        solved = f"{s['moves']['solved']}/{p['seeds']}"
        rows.append((
            f"moves to solve, median ({label}; solved {solved})",
            fmt(s["moves"]["median"], ".0f"),
            f"SB3 DQN {fmt(sb3_moves, '.0f')} ({sb3_solved})",
            fmt(ratio(s["moves"]["median"], sb3_moves)),
            "",
        ))  # fmt: skip
        rows.append((
            f"wall s to solve, median ({label})",
            fmt(s["wall"]["median"]),
            f"SB3 DQN {fmt(sb3_wall)}",
            fmt(ratio(s["wall"]["median"], sb3_wall)),
            "<= 10 s" if method == "default:2" else "",
        ))  # fmt: skip
    one, two = train["default"]["wall"]["median"], train["default:2"]["wall"]["median"]
    found = bench_train.wall_ratio(runs["default:2"], runs["default"])
    interval = "-" if found is None else f"95% bootstrap {found[1]:.2f}-{found[2]:.2f}"
    rows.append((
        "wall s to solve, median, 2 envs vs 1",
        fmt(two),
        f"1 env {fmt(one)}",
        f"{fmt(ratio(two, one))} ({interval})",
        "< 1",
    ))  # fmt: skip

    echo("video recorder against a bare renderer ...")
    video = bench_video.measure(repeats=p["repeats"])
    rows.append((
        "video: recorder fps (640x480, caption, H.264)",
        f"{video['recorder_fps']:.0f}",
        f"bare `mujoco.Renderer` {video['bare_fps']:.0f}",
        fmt(video["ratio"]),
        "",
    ))  # fmt: skip
    echo("Rerun recording against the same rollout unrecorded ...")
    rec = bench_recording.measure(repeats=p["repeats"])
    rows.append((
        f"Rerun: recorded rollout wall s ({rec['moves']} moves, `walls`)",
        f"{rec['recorded_s']:.2f}",
        f"unrecorded {rec['unrecorded_s']:.2f}",
        fmt(rec["ratio"]),
        "",
    ))  # fmt: skip
    loads.append(load())

    lines = [
        f"`python benchmarks/run.py{' --full' if full else ''}`, "
        f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {time.perf_counter() - started:.0f} s.",
        "",
        f"Machine: {machine()}. Load average {loads[0]} at the start, {loads[1]} at the end; "
        f"CPU steal (time the hypervisor gave other guests) {steal(counters, cpu_times())}.",
        "",
        "| measure | result | baseline (same run) | ratio | target |",
        "| --- | --- | --- | --- | --- |",
        *(f"| {' | '.join(row)} |" for row in rows),
        "",
        f"Training: physical `seed` maze, default preset, seeds 0-{p['seeds'] - 1}, budget "
        f"{BUDGET:,} moves; SB3 DQN with the tutorial's hyperparameters, seeds "
        f"0-{p['sb3_seeds'] - 1}; solved = the greedy move is optimal from every free cell and "
        f"the greedy episode from S is optimal on the physical env (`SolvedCheck`). "
        f"Training rate: the median of {p['rounds']} rounds of {p['train_moves']:,} moves.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="the long version (80 training seeds)")
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"default {RESULTS.name}")
    args = parser.parse_args(argv)
    table = run(args.full, echo=lambda *a: print(*a, file=sys.stderr, flush=True))
    print(table)
    args.out.write_text(table, encoding="utf-8")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
