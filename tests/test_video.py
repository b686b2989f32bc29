"""Video of episodes: frame timing and captions, the mp4 read back, GL checks, workers, CLI."""

from __future__ import annotations

import maze_mujoco  # noqa: F401  (first: without a display it sets MUJOCO_GL=egl for mujoco)

# isort: split
import functools
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from maze_mujoco.cli.render import main
from maze_mujoco.gl import check_gl
from maze_mujoco.layout import ACTION_NAMES, Layout, load_layout
from maze_mujoco.video import (
    DEFAULT_FPS,
    Mp4Writer,
    VideoError,
    caption_band,
    caption_mask,
    caption_text,
    check_fps,
    check_video_size,
    episode_frames,
    frame_types,
    frames_due,
    grid_moves,
    read_video,
    write_episode_video,
)

GRID_ID = "maze_mujoco:maze_mujoco/TreasureMazeGrid-v0"  # imports the package in workers
SMALL = {"width": 160, "height": 120}
SEED_SIZE = {"width": 320, "height": 240}
"""Big enough that the caption band stays above the maze's cells (about 40 px each)."""


def optimal(layout: Layout):
    """The first shortest-path move from the observed cell."""
    return lambda obs: layout.optimal_actions(layout.denormalise(obs))[0]


def decode(path: Path) -> tuple[dict, np.ndarray]:
    meta, frames = read_video(path)
    return meta, np.stack(list(frames))


@pytest.fixture(scope="module")
def seed_video(tmp_path_factory) -> tuple:
    """The optimal 8-move episode on ``seed``, top camera, small, decoded."""
    layout = load_layout("seed")
    path = tmp_path_factory.mktemp("video") / "optimal.mp4"
    stats = write_episode_video(layout, optimal(layout), path, **SEED_SIZE)
    meta, frames = decode(path)
    return stats, meta, frames


def robot_centre(frames: np.ndarray) -> np.ndarray:
    """Pixel ``(x, y)`` of the robot's blue body in every frame (NaN where it is not seen)."""
    r, g, b = (frames[..., i].astype(np.int16) for i in range(3))
    body = (r < 110) & (b - g > 70) & (b > 150)
    ys, xs = np.mgrid[0 : frames.shape[1], 0 : frames.shape[2]]
    count = body.sum(axis=(1, 2))
    with np.errstate(invalid="ignore"):
        x = (body * xs).sum(axis=(1, 2)) / count
        y = (body * ys).sum(axis=(1, 2)) / count
    return np.stack([x, y], axis=1)


# --- pure pieces -----------------------------------------------------------------------------


def test_frames_land_on_every_other_controller_update_at_25_fps():
    next_frame = frames_due(0.0, 0, DEFAULT_FPS)  # the frame at the episode start
    assert next_frame == 1
    due = []
    for update in range(1, 11):  # the controller's 20 ms updates
        n = frames_due(update * 0.02, next_frame, DEFAULT_FPS)
        due.append(n)
        next_frame += n
    assert due == [0, 1] * 5
    assert frames_due(0.04 - 1e-12, 1, DEFAULT_FPS) == 1  # float sums of 2 ms steps
    assert frames_due(0.2, 1, DEFAULT_FPS) == 5  # a caller that skipped ticks gets them all


@pytest.mark.parametrize(("seconds", "frames"), [(0.0, 1), (0.02, 1), (0.04, 2), (8.32, 209)])
def test_episode_frames_are_the_start_plus_one_per_tick(seconds, frames):
    assert episode_frames(seconds, DEFAULT_FPS) == frames


@pytest.mark.parametrize("fps", [1, 2, 5, 10, 25, 50])
def test_fps_dividing_the_control_rate_is_accepted(fps):
    check_fps(fps, 50.00000000000001)


@pytest.mark.parametrize("fps", [0, -25, 30, 60, 100, 24.0])
def test_fps_not_dividing_the_control_rate_is_refused(fps):
    with pytest.raises(ValueError, match="divide the controller's 50 Hz"):
        check_fps(fps, 50.0)


@pytest.mark.parametrize(("width", "height"), [(641, 480), (640, 7), (8, 8), (640.0, 480)])
def test_video_size_must_be_even_and_not_tiny(width, height):
    with pytest.raises(ValueError, match="even number of pixels"):
        check_video_size(width, height)


def test_caption_names_the_move_action_reward_and_return():
    assert "start" in caption_text(0, None, None, 0.0)
    running = caption_text(3, 1, None, -0.2)
    assert "move 3" in running and ACTION_NAMES[1] in running and "return -0.2" in running
    assert "reward ..." in running  # not known until the move ends
    done = caption_text(8, 2, 10.0, 9.3, episode=2, episodes=3)
    assert "episode 2/3" in done and "reward +10.0" in done and "return +9.3" in done


def test_caption_band_darkens_the_picture_and_draws_bright_text():
    mask = caption_mask(caption_text(3, 1, -0.1, -0.3), 640, 480)
    assert mask.shape[1] == 640 and 16 < mask.shape[0] < 48
    assert mask.max() == 255 and (mask > 0).mean() < 0.5
    rows = np.full((*mask.shape, 3), 200, dtype=np.uint8)
    band = caption_band(rows, mask)
    assert band.dtype == np.uint8 and band.shape == rows.shape
    assert band[mask == 0].max() < 100  # shaded background
    assert band[mask == 255].min() == 255  # white text


def test_writer_leaves_nothing_under_the_name_when_it_fails(tmp_path):
    path = tmp_path / "crash.mp4"
    with pytest.raises(RuntimeError, match="boom"), Mp4Writer(path, 64, 48, 25) as writer:
        writer.write(np.zeros((48, 64, 3), dtype=np.uint8))
        raise RuntimeError("boom")
    with pytest.raises(VideoError, match="no frames"):
        Mp4Writer(path, 64, 48, 25).close()
    assert list(tmp_path.iterdir()) == []


# --- the mp4 read back -----------------------------------------------------------------------


def test_video_lasts_the_episode_in_sim_time(seed_video):
    stats, meta, frames = seed_video
    (episode,) = stats.episodes
    assert (episode.outcome, episode.moves) == ("treasure", 8)
    assert len(frames) == stats.frames == episode_frames(stats.sim_seconds, DEFAULT_FPS)
    assert 0 <= len(frames) - stats.sim_seconds * DEFAULT_FPS <= 1 + 1e-6
    assert meta["fps"] == DEFAULT_FPS
    assert abs(meta["duration"] - stats.sim_seconds) <= 2 / DEFAULT_FPS


def test_video_has_the_asked_size_and_plays_everywhere(seed_video):
    stats, meta, frames = seed_video
    assert meta["size"] == (320, 240) and frames.shape[1:] == (240, 320, 3)
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    types = frame_types(stats.path)
    assert len(types) == len(frames) and types[0] == "I" and "B" not in types


def test_frames_show_the_robot_driving_smoothly(seed_video):
    _, _, frames = seed_video
    centre = robot_centre(frames)
    assert not np.isnan(centre).any()  # the robot is in every frame
    cell = 40  # pixels per cell at 320x240
    start, end = centre[0], centre[-1]
    assert end[0] - start[0] > 3.5 * cell and end[1] - start[1] > 3 * cell  # to the treasure
    steps = np.linalg.norm(np.diff(centre, axis=0), axis=1)
    assert steps.max() < cell / 8  # frames from inside the moves, not one per move
    assert (steps > 0.5).mean() > 0.5  # and it is moving in most of them
    picture = frames[:, 20:].astype(np.int16)  # below the caption band
    assert np.abs(picture[0] - picture[-1]).max() > 60


def test_default_size_and_follow_camera(tmp_path):
    layout = load_layout("tiny")
    path = tmp_path / "follow.mp4"
    stats = write_episode_video(layout, optimal(layout), path, camera="follow")
    meta, frames = decode(path)
    assert (stats.width, stats.height) == (640, 480) == meta["size"]
    assert frames.shape == (episode_frames(stats.sim_seconds, DEFAULT_FPS), 480, 640, 3)
    assert np.abs(frames[0].astype(np.int16) - frames[-1]).max() > 60


def test_caption_is_drawn_at_the_top_only(tmp_path):
    layout = load_layout("tiny")
    videos = []
    for caption in (True, False):
        path = tmp_path / f"caption-{caption}.mp4"
        write_episode_video(layout, optimal(layout), path, caption=caption, **SMALL)
        videos.append(decode(path)[1].astype(np.int16))
    with_caption, without = videos
    assert with_caption.shape == without.shape
    top = np.abs(with_caption[:, :8] - without[:, :8]).mean()
    bottom = np.abs(with_caption[:, 40:] - without[:, 40:]).mean()
    assert top > 20 and bottom < 3


def test_random_moves_are_seeded_and_episodes_follow_each_other(tmp_path):
    runs = [
        write_episode_video("tiny", None, tmp_path / f"r{i}.mp4", seed=7, max_moves=4, episodes=2,
                            width=64, height=48)
        for i in range(2)
    ]  # fmt: skip
    assert runs[0].episodes == runs[1].episodes
    assert len(runs[0].episodes) == 2
    for ep in runs[0].episodes:
        assert 1 <= ep.moves <= 4
        assert ep.frames == episode_frames(ep.sim_seconds, DEFAULT_FPS)
    assert len(decode(runs[0].path)[1]) == runs[0].frames


def test_a_wrapped_env_is_used_and_left_open(tmp_path):
    env = gym.make(GRID_ID, layout="tiny", render_mode="rgb_array", width=80, height=60)
    stats = write_episode_video(env, optimal(load_layout("tiny")), tmp_path / "e.mp4", **SMALL)
    assert stats.episodes[0].outcome == "treasure"
    assert grid_moves(env).listeners == []  # the recorder is gone
    env.reset(seed=1)
    assert env.render().shape == (60, 80, 3)  # the env's own rgb_array rendering still works
    env.close()


def test_a_crash_mid_episode_leaves_no_video(tmp_path):
    def policy(obs):
        if policy.calls == 2:
            raise KeyError("policy broke")
        policy.calls += 1
        return 1

    policy.calls = 0
    with pytest.raises(KeyError, match="policy broke"):
        write_episode_video("seed", policy, tmp_path / "crash.mp4", width=64, height=48)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"camera": "side"}, "camera must be one of top, follow"),
        ({"fps": 30}, "divide"),
        ({"width": 99}, "even"),
        ({"episodes": 0}, "at least 1"),
    ],
)
def test_bad_arguments_are_refused_before_rendering(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        write_episode_video("tiny", None, tmp_path / "x.mp4", **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_a_grid_env_is_required():
    with pytest.raises(ValueError, match="physical grid env"):
        write_episode_video(gym.make("maze_mujoco/TreasureMazeIdeal-v0"), None, "x.mp4")


# --- headless GL and worker processes --------------------------------------------------------


def test_check_gl_finds_the_headless_backend():
    assert check_gl() == os.environ["MUJOCO_GL"]


@pytest.mark.parametrize("backend", ["bogus", "osmesa"])
def test_a_missing_gl_backend_gives_advice_before_any_work(tmp_path, backend):
    out = tmp_path / "never.mp4"
    result = subprocess.run(
        [sys.executable, "-m", "maze_mujoco.cli", "render", "-o", str(out)],
        env={**os.environ, "MUJOCO_GL": backend},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert f"MUJOCO_GL='{backend}'" in result.stderr
    assert "libegl1 libgl1-mesa-dri" in result.stderr and "MUJOCO_GL=egl" in result.stderr
    assert "Traceback" not in result.stderr and not out.exists()


def test_rendering_inside_async_vector_env_workers():
    # forkserver: a forked child inherits this process's EGL state (tests above rendered),
    # and EGL does not survive a fork; forkserver workers start from a fresh interpreter.
    make = functools.partial(gym.make, GRID_ID, render_mode="rgb_array", width=64, height=48)
    envs = gym.vector.AsyncVectorEnv([make, make], context="forkserver")
    try:
        envs.reset(seed=[1, 2])
        before = envs.call("render")
        envs.step(np.array([1, 2]))  # right, down: both robots leave the start cell
        after = envs.call("render")
    finally:
        envs.close()
    for a, b in zip(before, after, strict=True):
        assert a.shape == b.shape == (48, 64, 3) and a.dtype == np.uint8
        assert a.std() > 10  # a picture, not a blank buffer
        assert np.abs(a.astype(np.int16) - b).max() > 60


def test_write_episode_video_in_a_worker_process(tmp_path):
    path = tmp_path / "worker.mp4"
    with ProcessPoolExecutor(1, mp_context=get_context("forkserver")) as pool:
        stats = pool.submit(write_episode_video, "tiny", None, path, width=64, height=48).result()
    assert path.is_file() and len(decode(path)[1]) == stats.frames > 1


# --- command line ----------------------------------------------------------------------------


def test_render_command_with_random_moves(tmp_path, capsys):
    out = tmp_path / "random.mp4"
    argv = ["-o", str(out), "--layout", "tiny", "--width", "64", "--height", "48",
            "--max-moves", "3", "--episodes", "2", "--camera", "follow"]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "random moves" in printed and "episode 2:" in printed
    assert decode(out)[0]["size"] == (64, 48)


def test_render_command_refuses_bad_input(tmp_path, capsys):
    assert main(["-o", str(tmp_path / "no" / "x.mp4")]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert main(["-o", str(tmp_path / "x.mp4"), "--fps", "30"]) == 2
    assert "divide" in capsys.readouterr().err


def test_render_command_with_a_checkpoint(tmp_path, capsys):
    from maze_mujoco.cli.train import main as train_main

    run = tmp_path / "run"
    train_argv = ["--env", "ideal", "--layout", "tiny", "--max-moves", "300", "--out", str(run),
                  "--no-progress", "--no-video", "--no-record"]  # fmt: skip
    assert train_main(train_argv) == 0
    capsys.readouterr()
    out = tmp_path / "trained.mp4"
    assert main([str(run), "-o", str(out), "--width", "64", "--height", "48"]) == 0
    assert f"checkpoint {run}" in capsys.readouterr().out
    assert len(decode(out)[1]) > 1
    assert main([str(run), "-o", str(out), "--layout", "seed"]) == 2
    assert "drives its own maze" in capsys.readouterr().err


def test_a_stuck_robot_is_labelled_stuck_not_a_move_limit(tmp_path):
    from maze_mujoco.grid import MoveController, make_grid_env

    env = make_grid_env("tiny", controller=MoveController(timeout=0.05))
    stats = write_episode_video(env, lambda obs: 1, tmp_path / "stuck.mp4", **SMALL)
    assert [e.outcome for e in stats.episodes] == ["stuck"]


def test_train_py_with_a_bad_gl_backend_gives_advice_not_a_traceback(tmp_path):
    root = Path(__file__).resolve().parents[1]
    result = subprocess.run(
        [sys.executable, str(root / "train.py"), "--out", str(tmp_path / "never")],
        env={**os.environ, "MUJOCO_GL": "bogus"}, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2 and "MUJOCO_GL='bogus'" in result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "never").exists()
