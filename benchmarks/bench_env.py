"""Physics cost of a grid move, against plain ``mujoco.mj_step`` on the same compiled model.

Runs random moves on the physical grid env, recording every wheel command the controller sent,
then replays exactly those commands from the same states with nothing but ``mj_step`` (same
model, same trajectory). The ratio of physics steps per second is the share of the move loop's
wall time that is physics; the rest is the controller, arrival test and snapping in Python.

    python benchmarks/bench_env.py [--moves 2000] [--layout seed]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from maze_mujoco.grid import make_grid_env


def measure(layout: str, moves: int, seed: int) -> dict[str, float]:
    """Time ``moves`` random moves and the bare ``mj_step`` replay of the same physics."""
    env = make_grid_env(layout)
    model, data, substeps = env.base.model, env.base.data, env.controller.substeps
    rng = np.random.default_rng(seed)
    state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
    size = mujoco.mj_stateSize(model, state_spec)
    episodes: list[tuple[np.ndarray, list[np.ndarray]]] = []

    def remember(base) -> None:
        episodes[-1][1].append(base.data.ctrl.copy())

    env.listeners.append(remember)

    # The baseline: the same commands, the same states, only mj_step in the loop. The wrapper
    # zeroes the wheels between moves, which the recorded commands already include. Each
    # episode is replayed as soon as it ends, so drift in machine load hits both sides alike.
    def replay(state: np.ndarray, commands: list[np.ndarray]) -> float:
        mujoco.mj_setState(model, data, state, state_spec)
        mujoco.mj_forward(model, data)
        t0 = time.perf_counter()
        for ctrl in commands:
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data, substeps)
        return time.perf_counter() - t0

    sim_times, steps, wall, done = [], 0, 0.0, True
    replay_wall, replay_steps = 0.0, 0
    for k in range(moves):
        if done:
            start = env.layout.free_cells[rng.integers(len(env.layout.free_cells))]
            env.reset(seed=int(rng.integers(2**31)), options={"start_cell": start})
            state = np.empty(size)
            mujoco.mj_getState(model, data, state, state_spec)
            episodes.append((state, []))
        action = int(rng.integers(4))
        t0 = time.perf_counter()
        _, _, terminated, truncated, info = env.step(action)
        wall += time.perf_counter() - t0
        sim_times.append(info["sim_time"])
        steps += info["physics_steps"]
        done = terminated or truncated
        if done or k == moves - 1:
            replay_wall += replay(*episodes[-1])
            replay_steps += len(episodes[-1][1]) * substeps
    env.listeners.clear()

    return {
        "moves": moves,
        "sim_s_per_move_mean": float(np.mean(sim_times)),
        "sim_s_per_move_max": float(np.max(sim_times)),
        "moves_per_s": moves / wall,
        "steps_per_s": steps / wall,
        "raw_steps_per_s": replay_steps / replay_wall,
        "physics_ratio": (steps / wall) / (replay_steps / replay_wall),
        "steps_checked": float(steps == replay_steps),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--moves", type=int, default=2000, help="random moves to time")
    parser.add_argument("--layout", default="seed", help="layout name, text or file")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random moves")
    args = parser.parse_args()
    r = measure(args.layout, args.moves, args.seed)
    print(f"layout {args.layout}, {r['moves']} random moves from random free cells")
    mean, peak = r["sim_s_per_move_mean"], r["sim_s_per_move_max"]
    print(f"sim time per move      mean {mean:.3f} s, max {peak:.3f} s")
    print(f"moves per second       {r['moves_per_s']:.0f}")
    print(f"physics steps/s, moves {r['steps_per_s']:.0f}")
    print(
        f"physics steps/s, bare  {r['raw_steps_per_s']:.0f}  (mj_step replay of the same commands)"
    )
    print(f"ratio                  {r['physics_ratio']:.3f}  (target >= 0.9)")
    assert r["steps_checked"], "replay ran a different number of steps"


if __name__ == "__main__":
    main()
