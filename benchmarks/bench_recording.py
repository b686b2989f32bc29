"""Wall time of a recorded rollout against the same rollout unrecorded, measured in one run.

    python benchmarks/bench_recording.py [--layout walls] [--episodes 5] [--repeats 5] [--camera]

Both sides build the physical grid env and drive the same episodes (same seed, same moves);
the recorded side also writes the ``.rrd`` file. Prints the median of each and their ratio.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from maze_mujoco.grid import make_grid_env
from maze_mujoco.layout import MAX_EPISODE_MOVES, Layout, load_layout
from maze_mujoco.recording import CAMERA_SIZE, record_episodes
from maze_mujoco.rollout import QFunction


def optimal_q(layout: Layout) -> QFunction:
    """A Q-function that prefers the BFS-shortest moves: a stand-in for a trained network."""
    dist = layout.distances_to_treasure()

    def one(obs: np.ndarray) -> list[float]:
        cell = layout.denormalise(obs)
        return [-dist.get(layout.move(cell, a), 99) for a in range(4)]

    def q(obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        return np.array(one(obs) if obs.ndim == 1 else [one(o) for o in obs], dtype=float)

    return q


def unrecorded(
    layout: Layout, q_function: QFunction, episodes: int, seed: int, epsilon: float, camera: bool
) -> list[float]:
    """The rollout :func:`record_episodes` drives, without a recording; returns the returns."""
    size = dict(zip(("width", "height"), CAMERA_SIZE, strict=True)) if camera else {}
    env = make_grid_env(layout, **size)
    rng = np.random.default_rng(seed)
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed if k == 0 else None)
        ret = 0.0
        for _ in range(MAX_EPISODE_MOVES):
            q = np.asarray(q_function(obs), dtype=np.float64)
            explored = rng.random() < epsilon
            action = int(rng.integers(4)) if explored else int(np.argmax(q))
            obs, reward, terminated, truncated, _ = env.step(action)
            ret += float(reward)
            if terminated or truncated:
                break
        returns.append(ret)
    env.close()
    return returns


def measure(
    layout_name: str = "walls",
    episodes: int = 5,
    epsilon: float = 0.3,
    repeats: int = 5,
    seed: int = 0,
    camera: bool = False,
) -> dict[str, Any]:
    """Median wall seconds of the unrecorded and the recorded rollout, interleaved."""
    layout = load_layout(layout_name)
    q = optimal_q(layout)
    plain, recorded = [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.rrd"
        for _ in range(repeats):
            t0 = time.perf_counter()
            base = unrecorded(layout, q, episodes, seed, epsilon, camera)
            t1 = time.perf_counter()
            stats = record_episodes(
                layout, q, path, episodes=episodes, seed=seed, epsilon=epsilon,
                camera_frames=camera,
            )  # fmt: skip
            t2 = time.perf_counter()
            plain.append(t1 - t0)
            recorded.append(t2 - t1)
            if not np.allclose(base, stats.returns):
                raise SystemExit(f"the two rollouts differ: {base} vs {stats.returns}")
        size = path.stat().st_size
    a, b = statistics.median(plain), statistics.median(recorded)
    return {
        "layout": layout.name,
        "moves": sum(stats.moves),
        "frames": stats.frames,
        "camera_frames": stats.camera_frames,
        "bytes": size,
        "unrecorded_s": a,
        "recorded_s": b,
        "ratio": b / a,
    }


def main() -> None:
    """Time both sides ``--repeats`` times, interleaved, and print medians and the ratio."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", default="walls")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--epsilon", type=float, default=0.3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--camera", action="store_true", help="record camera frames too")
    args = parser.parse_args()
    m = measure(args.layout, args.episodes, args.epsilon, args.repeats, args.seed, args.camera)
    print(
        f"{m['layout']}: {args.episodes} episodes, {m['moves']} moves, {m['frames']} robot "
        f"frames, {m['camera_frames']} camera frames, file {m['bytes'] / 1e6:.2f} MB"
    )
    a, b = m["unrecorded_s"], m["recorded_s"]
    print(f"unrecorded {a:.3f} s   recorded {b:.3f} s   (median of {args.repeats})")
    print(f"recorded / unrecorded = {b / a:.3f}  (overhead {100 * (b / a - 1):+.1f}%)")


if __name__ == "__main__":
    main()
