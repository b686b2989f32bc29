"""``maze-mujoco sweep``: one training run per point of a grid, on Ray (local or a cluster)."""

from __future__ import annotations

import argparse
import shlex
import sys
from datetime import datetime
from pathlib import Path

from maze_mujoco.cli.args import ArgumentParser
from maze_mujoco.config import PRESETS
from maze_mujoco.envs import ENV_IDS
from maze_mujoco.sweep import parse_grid, parse_seeds, plan, run_sweep

DESCRIPTION = """\
Train one run per point of a grid of seeds, layouts and training fields, in parallel on Ray
(Tune): a local Ray with this machine's cores by default, or the cluster at --address.

Every trial writes the run folder python train.py writes, under DIR/runs/<trial>, without the
video and recordings unless asked. DIR/results.csv gets a row per trial as it ends (its grid
values, seed, layout, solved, moves_to_solve, wall_seconds, the all-cells optimal rate, the
final return and the status: ok, or the error's line); DIR/summary.md and DIR/moves.png sum it
up per configuration. Re-run the same command with --resume to skip the finished trials.

examples:
  maze-mujoco sweep --seeds 0-39 --env ideal --out sweeps/seeds
  maze-mujoco sweep --seeds 0-9 --layout seed --layout maze7 --grid gamma=0.9,0.99 --out g
  RAY_ADDRESS=ray://head:10001 maze-mujoco sweep --seeds 0-99 --out /shared/sweeps/s100
"""


def build_parser(prog: str | None) -> ArgumentParser:
    """The sweep's flags."""
    parser = ArgumentParser(
        prog=prog, description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--seeds", default="0-3", help="seeds: ranges and lists, e.g. 0-39 or 1,3,5 (default: 0-3)"
    )
    parser.add_argument(
        "--layout",
        action="append",
        default=None,
        metavar="LAYOUT",
        help="a layout name, map or file; repeat for several (default: seed)",
    )
    parser.add_argument(
        "--preset",
        choices=tuple(PRESETS),
        default="default",
        help="hyperparameter preset of every trial (default: default)",
    )
    parser.add_argument(
        "--env",
        choices=tuple(ENV_IDS),
        default="physical",
        help="env to train on (default: physical)",
    )
    parser.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="values of a training field (any flag of python train.py, with "
        "underscores or dashes); repeat for several: the trials are the product",
    )
    parser.add_argument(
        "--out", default=None, help="the sweep's folder (default: sweeps/<date>-<time>)"
    )
    parser.add_argument(
        "--cpus-per-trial",
        type=int,
        default=1,
        help="CPUs Ray gives each trial, and its torch threads (default: 1)",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="a running Ray cluster to use (default: $RAY_ADDRESS, else a local "
        "Ray that stops at the end)",
    )
    parser.add_argument(
        "--video",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="write each trial's episode.mp4 (default: False)",
    )
    parser.add_argument(
        "--record",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="write each trial's Rerun recordings (default: False)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the sweep in --out: skip the trials that finished",
    )
    return parser  # fmt: skip


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """Plan, run, report; 2 on bad input, 1 if a trial failed, 130 on Ctrl-C."""
    prog = prog or "maze-mujoco sweep"
    argv = sys.argv[1:] if argv is None else argv
    ns = build_parser(prog).parse_args(argv)
    try:
        import ray  # noqa: F401
    except ImportError:
        print(f"{prog}: error: sweeps need Ray: pip install -e '.[sweep]'", file=sys.stderr)
        return 2
    out = Path(ns.out or f"sweeps/{datetime.now():%Y%m%d-%H%M%S}")
    try:
        sweep = plan(parse_seeds(ns.seeds), ns.layout or ["seed"], parse_grid(ns.grid),
                     ns.preset, ns.env, ns.video, ns.record, ns.cpus_per_trial)  # fmt: skip
        print(f"{len(sweep.trials)} trials ({ns.preset}, {ns.env}) -> {out}", flush=True)
        result = run_sweep(sweep, out, ns.address, ns.resume,
                           echo=lambda line: print(line, file=sys.stderr, flush=True))  # fmt: skip
    except ValueError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    for path in result.files:
        print(f"wrote {path}")
    print(f"wall {result.wall_seconds:.1f} s, Ray start-up {result.ray_start_seconds:.1f} s"
          + (f"; skipped {result.skipped} finished trials" if result.skipped else ""))  # fmt: skip
    if result.failed:
        print(f"{prog}: {len(result.failed)} trials failed:", file=sys.stderr)
        for line in result.failed:
            print(f"  {line}", file=sys.stderr)
    if result.interrupted:
        again = shlex.join(["maze-mujoco", "sweep", *argv, *([] if ns.resume else ["--resume"])])
        if not ns.out:
            again += f" --out {shlex.quote(str(out))}"
        print(f"interrupted: {len(result.rows)} of {len(sweep.trials)} trials have a row; "
              f"continue with: {again}")  # fmt: skip
        return 130
    return 1 if result.failed else 0
