"""Speed of the video recorder against a bare ``mujoco.Renderer``, measured in the same run.

Both render the same robot states (those of the optimal episode on ``seed``, one per 25 fps
tick) from the same camera at the same size: the bare loop calls ``update_scene`` and
``render``; the recorder also captions every frame and pipes it to ffmpeg (H.264), the file
finished and closed inside the timing. Then the whole optimal episode is rendered end to end
(physics, controller, recorder) with :func:`write_episode_video`.

    python benchmarks/bench_video.py [--width 640 --height 480 --camera top --repeats 5]
"""

from __future__ import annotations

import maze_mujoco  # noqa: F401  (first: without a display it sets MUJOCO_GL=egl for mujoco)

# isort: split
import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from maze_mujoco.grid import make_grid_env
from maze_mujoco.layout import Layout, load_layout
from maze_mujoco.video import (
    DEFAULT_FPS,
    FrameRecorder,
    Mp4Writer,
    caption_text,
    write_episode_video,
)


def optimal_policy(layout: Layout):
    """The first shortest-path move from the observed cell."""
    return lambda obs: layout.optimal_actions(layout.denormalise(obs))[0]


def episode_states(layout: Layout, fps: int) -> list[np.ndarray]:
    """``qpos`` of the robot at every video tick of the optimal episode."""
    env = make_grid_env(layout)
    policy = optimal_policy(layout)
    states: list[np.ndarray] = []
    tick = 1.0 / fps

    def keep(base) -> None:
        if base.data.time + 1e-6 >= len(states) * tick:
            states.append(base.data.qpos.copy())

    obs, _ = env.reset(seed=0)
    keep(env.unwrapped)
    env.listeners.append(keep)
    done = False
    while not done:
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        done = terminated or truncated
    env.close()
    return states


def bare_fps(base, states: list[np.ndarray], width: int, height: int, camera: str) -> float:
    """Frames per second of ``update_scene`` + ``render`` alone."""
    model, data = base.model, base.data
    frame = np.empty((height, width, 3), dtype=np.uint8)  # reused, as the recorder does
    with mujoco.Renderer(model, height, width) as renderer:
        renderer.update_scene(data, camera=camera)
        renderer.render(out=frame)  # warm up: the first frame compiles shaders
        start = time.perf_counter()
        for qpos in states:
            data.qpos[:] = qpos
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            renderer.render(out=frame)
        return len(states) / (time.perf_counter() - start)


def recorder_fps(base, states: list[np.ndarray], width: int, height: int, camera: str) -> float:
    """Frames per second of the recorder: render, caption, encode, file closed."""
    model, data = base.model, base.data
    with tempfile.TemporaryDirectory() as tmp:
        writer = Mp4Writer(Path(tmp) / "bench.mp4", width, height, DEFAULT_FPS)
        recorder = FrameRecorder(writer, camera)
        warm = Mp4Writer(Path(tmp) / "warm.mp4", width, height, DEFAULT_FPS)
        warm_up = FrameRecorder(warm, camera)
        warm_up.start(base)
        warm_up.finish()
        warm_up.close()
        warm.close()
        start = time.perf_counter()
        data.time = 0.0
        recorder.set_caption(caption_text(0, None, None, 0.0))
        recorder.start(base)
        for k, qpos in enumerate(states[1:], 1):
            if k % DEFAULT_FPS == 0:  # a new caption every second, as moves would bring
                recorder.set_caption(caption_text(k // DEFAULT_FPS, 1, None, -0.1 * k))
            data.qpos[:] = qpos
            data.time = k / DEFAULT_FPS
            mujoco.mj_forward(model, data)
            recorder(base)
        recorder.finish()
        recorder.close()
        writer.close()
        elapsed = time.perf_counter() - start
        assert writer.frames == len(states), (writer.frames, len(states))
    return len(states) / elapsed


def measure(
    width: int = 640, height: int = 480, camera: str = "top", repeats: int = 5
) -> dict[str, Any]:
    """Median fps of the bare renderer and of the recorder, interleaved, and one whole episode."""
    layout = load_layout("seed")
    states = episode_states(layout, DEFAULT_FPS)
    env = make_grid_env(layout, width=width, height=height)
    base = env.unwrapped
    base.reset(seed=0)
    bare, rec = [], []
    for _ in range(repeats):  # interleaved, so drift in machine load hits both
        bare.append(bare_fps(base, states, width, height, camera))
        rec.append(recorder_fps(base, states, width, height, camera))
    env.close()
    with tempfile.TemporaryDirectory() as tmp:
        stats = write_episode_video(
            layout, optimal_policy(layout), Path(tmp) / "optimal.mp4",
            camera=camera, width=width, height=height,
        )  # fmt: skip
    b, r = statistics.median(bare), statistics.median(rec)
    return {
        "frames": len(states),
        "bare_fps": b,
        "recorder_fps": r,
        "ratio": r / b,
        "bare_runs": bare,
        "recorder_runs": rec,
        "episode": stats.episodes[0],
        "sim_seconds": stats.sim_seconds,
        "wall_seconds": stats.wall_seconds,
        "video_frames": stats.frames,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--camera", default="top", choices=("top", "follow"))
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    m = measure(args.width, args.height, args.camera, args.repeats)
    b, r, bare, rec = m["bare_fps"], m["recorder_fps"], m["bare_runs"], m["recorder_runs"]
    print(
        f"{m['frames']} frames {args.width}x{args.height} camera {args.camera}, median of "
        f"{args.repeats}"
    )
    print(f"  bare mujoco.Renderer  {b:7.1f} fps   ({', '.join(f'{x:.1f}' for x in bare)})")
    print(f"  recorder (+caption, H.264 mp4) {r:7.1f} fps   ({', '.join(f'{x:.1f}' for x in rec)})")
    print(f"  ratio recorder / bare {m['ratio']:.2f}")
    ep = m["episode"]
    print(
        f"optimal episode end to end: {ep.moves} moves, {ep.outcome}, {m['sim_seconds']:.2f} s "
        f"sim, {m['video_frames']} frames in {m['wall_seconds']:.2f} s wall "
        f"({m['sim_seconds'] / m['wall_seconds']:.2f}x real time)"
    )


if __name__ == "__main__":
    main()
