"""Soak: a long physical training run, recorded live; memory and open files must stay flat.

    python benchmarks/soak.py                      # 100,000 physical moves (~10 min, 2 cores)
    python benchmarks/soak.py --moves 20000 --reports 20 --out /tmp/soak

The real trainer runs in the main thread: ``start_run`` + ``train_run`` on the physical seed
maze with ``--keep-going`` (it never stops early), a checkpoint every ``--checkpoint-every``
moves and its ``episodes.csv``. A watcher thread follows ``episodes.csv`` as the trainer writes
it (one row per episode, line-buffered) and logs every row to a live ``TrainingRecorder``
(``training.rrd``, a policy snapshot every 100 episodes), and every ``moves / reports`` moves
samples the process's resident memory (``VmRSS`` of ``/proc/self/status``), its open file
descriptors (``/proc/self/fd``) and threads. The verdict compares the median of the last
quarter of the samples with that of the first quarter. Linux only (``/proc``).

A live recorder cuts a Rerun chunk per entity at every batching tick, and the file sink keeps
each chunk's manifest entry in memory until it writes the footer. At Rerun's default tick
(0.2 s) this soak grew about 2 MiB per 1,000 moves; ``TrainingRecorder.FLUSH_SECONDS`` (10 s)
keeps it flat. Without the recorder, or with ``write_footer=False``, it was flat already.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import asdict
from pathlib import Path

from maze_mujoco.config import preset_config
from maze_mujoco.policy import Policy
from maze_mujoco.recording import TrainingRecorder
from maze_mujoco.runs import parse_episode_row, prepare_run_dir, write_json
from maze_mujoco.trainer import start_run, train_run

RSS_LIMIT = (0.10, 50.0)
"""Flat memory: the last quarter's median RSS at most 10 % and 50 MiB above the first's."""
FD_LIMIT = 2
"""Flat files: the last quarter's most open descriptors at most this many above the first's."""
POLICY_EVERY = 100
"""Episodes between policy-map snapshots in training.rrd."""


def rss_mib() -> float:
    """Resident memory of this process in MiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def open_fds() -> int:
    """Open file descriptors of this process (the listing's own one not counted)."""
    return len(os.listdir("/proc/self/fd")) - 1


def parse_row(header: list[str], line: str) -> dict[str, object]:
    """One ``episodes.csv`` row as a dict, numbers as numbers."""
    return parse_episode_row(dict(zip(header, line.rstrip("\r\n").split(","), strict=True)))


class Watcher(threading.Thread):
    """Follows the episode log into a live recorder and samples memory and files by moves."""

    def __init__(self, run, recorder: TrainingRecorder, every: int):
        super().__init__(daemon=True)
        self.trainer, self.recorder, self.every = run, recorder, every
        self.samples: list[dict[str, float]] = []
        self.stop = threading.Event()
        self._offset, self._header, self._partial = 0, None, ""
        self._next = every
        self._t0 = time.perf_counter()
        self._policy = Policy(run.agent.online, run.layout, run.config)

    def follow(self) -> None:
        """Log the episode rows written since the last call."""
        path = self.trainer.run_dir / "episodes.csv"
        if not path.exists():
            return
        with open(path, encoding="utf-8", newline="") as f:
            f.seek(self._offset)
            text = self._partial + f.read()
            self._offset = f.tell()
        lines = text.splitlines(keepends=True)
        self._partial = lines.pop() if lines and not lines[-1].endswith("\n") else ""
        for line in lines:
            if self._header is None:
                self._header = line.rstrip("\r\n").split(",")
                continue
            row = parse_row(self._header, line)
            self.recorder.log_episode(row)
            if int(row["episode"]) % POLICY_EVERY == 0:
                self.recorder.log_policy(row, self.trainer.layout, self._policy)

    def sample(self, moves: int) -> None:
        ckpt = self.trainer.run_dir / "checkpoint.pt"
        self.samples.append(
            {
                "moves": moves,
                "seconds": time.perf_counter() - self._t0,
                "rss_mib": rss_mib(),
                "fds": open_fds(),
                "threads": threading.active_count(),
                "episodes": self.recorder.rows,
                "checkpoint_kib": ckpt.stat().st_size / 1024 if ckpt.exists() else 0.0,
            }
        )
        s = self.samples[-1]
        print(
            f"{moves:>8} moves {s['seconds']:7.1f} s  rss {s['rss_mib']:7.1f} MiB  "
            f"fds {s['fds']:3d}  threads {s['threads']:2d}  episodes {s['episodes']:6d}  "
            f"checkpoint {s['checkpoint_kib']:7.1f} KiB",
            flush=True,
        )

    def run(self) -> None:
        """Poll ten times a second until stopped."""
        while not self.stop.wait(0.1):
            self.follow()
            moves = self.trainer.agent.moves
            if moves >= self._next:
                self.sample(moves)
                self._next += self.every


def verdict(samples: list[dict[str, float]]) -> tuple[bool, str]:
    """Flat or not: the last quarter's samples against the first quarter's."""
    q = max(1, len(samples) // 4)
    first, last = samples[:q], samples[-q:]
    rss0 = statistics.median(s["rss_mib"] for s in first)
    rss1 = statistics.median(s["rss_mib"] for s in last)
    fd0, fd1 = max(s["fds"] for s in first), max(s["fds"] for s in last)
    grow = rss1 - rss0
    rss_flat = grow <= max(RSS_LIMIT[0] * rss0, 0.0) and grow <= RSS_LIMIT[1]
    fd_flat = fd1 - fd0 <= FD_LIMIT
    text = (
        f"rss: first quarter median {rss0:.1f} MiB, last quarter {rss1:.1f} MiB "
        f"({grow:+.1f} MiB, {grow / rss0:+.1%}) -> {'flat' if rss_flat else 'GROWING'}; "
        f"open fds: {fd0} -> {fd1} -> {'flat' if fd_flat else 'GROWING'}"
    )
    return rss_flat and fd_flat, text


def main(argv: list[str] | None = None) -> int:
    """Run the soak and print the samples and the verdict; exit 1 if anything grew."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--moves", type=int, default=100_000, help="physical training moves")
    parser.add_argument("--reports", type=int, default=20, help="memory samples over the run")
    parser.add_argument("--checkpoint-every", type=int, default=2_000, help="moves per save")
    parser.add_argument("--layout", default="seed", help="maze: a name, text map or file")
    parser.add_argument("--out", default=None, help="run folder (default: a new temp folder)")
    args = parser.parse_args(argv)
    if args.moves < args.reports or args.reports < 4:
        parser.error("need --reports >= 4 and --moves >= --reports")
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="maze-soak-"))
    cfg = preset_config(
        "default", env="physical", layout=args.layout, max_moves=args.moves, keep_going=True,
        checkpoint_every=args.checkpoint_every, eval_episodes=1, progress=False, video=False,
        record=False, out=str(out),
    )  # fmt: skip
    run = start_run(cfg, prepare_run_dir(out, overwrite=False))
    write_json(out / "config.json", asdict(cfg))
    print(
        f"soak: {args.moves} physical moves on {run.layout.name!r}, a checkpoint every "
        f"{args.checkpoint_every}, live training.rrd -> {out}",
        flush=True,
    )
    recorder = TrainingRecorder(out / "training.rrd", {"config": dataclasses.asdict(cfg)})
    watcher = Watcher(run, recorder, args.moves // args.reports)
    watcher.start()
    t0 = time.perf_counter()
    try:
        metrics = train_run(run)
    finally:
        watcher.stop.set()
        watcher.join()
        watcher.follow()
        if not watcher.samples or watcher.samples[-1]["moves"] < run.agent.moves:
            watcher.sample(run.agent.moves)
        recorder.close()
    seconds = time.perf_counter() - t0
    ok, text = verdict(watcher.samples)
    print(
        f"done: {metrics['moves']} moves, {metrics['episodes']} episodes in {seconds:.0f} s "
        f"({metrics['moves'] / seconds:.0f} moves/s); training.rrd "
        f"{(out / 'training.rrd').stat().st_size / 1024:.0f} KiB, {recorder.rows} episodes logged"
    )
    print(text)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
