"""A sweep on Ray against the same trials one after another, in the same run.

    python benchmarks/bench_sweep.py                   # 16 physical trials, seeds 0-15
    python benchmarks/bench_sweep.py --trials 4 --env ideal

First the trials run one after another in this process (``run_experiment``, what a loop over
``python train.py`` does), then as one ``maze-mujoco sweep`` on a local Ray with this
machine's cores. Reported: the serial wall time, the sweep's wall time (Ray's start-up apart),
their ratio, and the serial sum of the sweep trials' own wall times (each trial shares the
machine with the others, so that sum runs above the serial run's). Ray runs its workers at a
lower priority (nice 15): on a busy machine they get what is left.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    """Run both ways and print one table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=16, help="seeds 0..N-1 (default 16)")
    parser.add_argument("--env", choices=("physical", "ideal"), default="physical")
    parser.add_argument("--layout", default="seed")
    args = parser.parse_args(argv)

    import torch

    from maze_mujoco.experiment import run_experiment
    from maze_mujoco.sweep import plan, read_results, run_sweep

    torch.set_num_threads(1)
    sweep = plan(list(range(args.trials)), [args.layout], {}, env=args.env)
    with tempfile.TemporaryDirectory() as tmp:
        serial_dir, sweep_dir = Path(tmp) / "serial", Path(tmp) / "sweep"
        start = time.perf_counter()
        for trial in sweep.trials:
            run_experiment(sweep.config(trial, serial_dir))
        serial = time.perf_counter() - start
        print(f"serial: {args.trials} trials in {serial:.1f} s", file=sys.stderr)
        result = run_sweep(sweep, sweep_dir, echo=lambda line: print(line, file=sys.stderr))
        rows = read_results(sweep_dir / "results.csv")
    own = sum(float(r["wall_seconds"]) for r in rows if r["status"] == "ok")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"\n{args.trials} {args.env} training trials on `{args.layout}`, {cores} cores\n")
    print("| measure | result |")
    print("| --- | --- |")
    print(f"| one after another (wall s) | {serial:.1f} |")
    print(f"| sweep on a local Ray (wall s, start-up apart) | {result.wall_seconds:.1f} |")
    print(f"| speed-up, one after another / sweep | {serial / result.wall_seconds:.2f} |")
    print(f"| Ray start-up (s) | {result.ray_start_seconds:.1f} |")
    print(f"| serial sum of the sweep trials' own wall s | {own:.1f} "
          f"({own / result.wall_seconds:.2f} x the sweep's wall) |")  # fmt: skip
    print(f"| trials ok | {sum(r['status'] == 'ok' for r in rows)}/{args.trials} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
