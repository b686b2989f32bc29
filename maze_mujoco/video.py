"""Offscreen video of episodes: frames captured in sim time while the robot drives, as H.264 mp4.

A :class:`FrameRecorder` listens to the grid wrapper's controller updates (every 20 ms of sim
time) and renders a frame whenever the sim clock reaches the next tick of a fixed video rate,
so the video shows the motion inside each move and lasts as long as the episode in sim time.
The rate must divide the controller's 50 Hz (25 fps by default) so every frame lands exactly on
an update; frame ``k`` of an episode shows the robot at ``k / fps`` seconds after its reset, the
first one before the first move. Each frame carries a caption: the move in progress and its
action, then its reward and the return once it ends (the last frame of a move shows its
outcome). :class:`Mp4Writer` pipes the frames to the ffmpeg that ``imageio-ffmpeg`` ships:
H.264, yuv420p, no B-frames, ``+faststart``, which browsers and Rerun's video player play.

Renderers are created lazily, at the first frame, in the process that renders;
:func:`maze_mujoco.gl.check_gl` says beforehand whether this machine can render at all.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING

import numpy as np
from PIL import Image, ImageDraw, ImageFont, features

from maze_mujoco.grid import GridMoves, make_grid_env
from maze_mujoco.layout import ACTION_NAMES, MAX_EPISODE_MOVES, Layout, load_layout
from maze_mujoco.rollout import (
    Actor,
    Decision,
    Episode,
    Listener,
    Step,
    epsilon_greedy,
    run_episode,
)
from maze_mujoco.scene import CAMERAS

if TYPE_CHECKING:
    import gymnasium as gym
    import mujoco

    from maze_mujoco.env import TreasureMazeEnv

DEFAULT_FPS = 25
"""Video frames per second of sim time: half the controller's 50 Hz, every other update."""

DEFAULT_WIDTH, DEFAULT_HEIGHT = 640, 480

TIME_TOLERANCE = 1e-6
"""Sim-time slack (s) when comparing the clock to a frame tick: float sums of 2 ms steps."""

CAPTION_SHADE = 115
"""The caption band darkens the picture under it to CAPTION_SHADE / 256 of its brightness."""

FFMPEG_OUTPUT = (
    "-c:v", "libx264",
    "-pix_fmt", "yuv420p",  # 4:2:0 chroma: the one pixel format every H.264 player decodes
    "-bf", "0",  # no B-frames: decode order == display order (Rerun, browser players)
    "-preset", "veryfast",
    "-crf", "23",
    "-movflags", "+faststart",  # index first, so a browser can start before the download ends
    "-f", "mp4",  # the file is written under a temporary name, so name the format
)  # fmt: skip
"""The encoder's options: H.264 that plays everywhere."""


class VideoError(RuntimeError):
    """Rendering or encoding failed; the message says why."""


# --- pure pieces -----------------------------------------------------------------------------


def control_rate(env: GridMoves) -> float:
    """Controller updates per second of sim time of a grid env (50 Hz by default)."""
    return 1.0 / (env.base.model.opt.timestep * env.controller.substeps)


def check_camera(camera: str) -> None:
    """Raise ValueError unless ``camera`` names one of the scene's cameras."""
    if camera not in CAMERAS:
        raise ValueError(f"camera must be one of {', '.join(CAMERAS)}, got {camera!r}")


def check_video_size(width: int, height: int) -> None:
    """Raise ValueError unless ``width`` x ``height`` can be encoded as yuv420p H.264."""
    for name, value in (("width", width), ("height", height)):
        if not isinstance(value, int) or value < 16 or value % 2:
            raise ValueError(f"video {name} must be an even number of pixels >= 16, got {value!r}")


def check_fps(fps: int, rate: float) -> None:
    """Raise ValueError unless ``fps`` divides the controller ``rate`` (frames land on updates)."""

    def divides(n: object) -> bool:
        ratio = rate / n if isinstance(n, int) and n > 0 else 0.0
        return ratio >= 1 and abs(ratio - round(ratio)) < 1e-9

    if not divides(fps):
        choices = ", ".join(str(n) for n in range(1, round(rate) + 1) if divides(n))
        raise ValueError(
            f"fps must divide the controller's {rate:g} Hz update rate so every frame lands on an "
            f"update; choose one of {choices}, got {fps!r}"
        )


def frames_due(elapsed: float, next_frame: int, fps: int) -> int:
    """How many frame ticks, from ``next_frame`` on, the clock has reached at ``elapsed`` s."""
    reached = math.floor(elapsed * fps + TIME_TOLERANCE) + 1
    return max(0, reached - next_frame)


def episode_frames(sim_seconds: float, fps: int) -> int:
    """Frames of an episode of ``sim_seconds``: the start, then one per tick of ``1 / fps`` s."""
    return frames_due(sim_seconds, 0, fps)


def caption_text(
    move: int,
    action: int | None,
    reward: float | None,
    ret: float,
    episode: int = 1,
    episodes: int = 1,
) -> str:
    """One caption line: episode, move and action, the move's reward once known, the return."""
    head = f"episode {episode}/{episodes}   " if episodes > 1 else ""
    if action is None:
        return f"{head}start   |   return {ret:+.1f}"
    shown = f"{reward:+.1f}" if reward is not None else "..."
    return f"{head}move {move}  {ACTION_NAMES[action]}   |   reward {shown}   |   return {ret:+.1f}"


@functools.lru_cache(maxsize=16)
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    # Pillow embeds a scalable font when it has FreeType, else only a fixed 11 px bitmap font.
    return ImageFont.load_default(size if features.check("freetype2") else None)


@functools.lru_cache(maxsize=256)
def caption_mask(text: str, width: int, height: int) -> np.ndarray:
    """The text's coverage (uint8, band height x ``width``) for a frame ``height`` px tall."""
    size = max(8, height // 30)  # 16 px at 480: the band stays above the top row of cells
    font = _font(size)
    while size > 8 and font.getbbox(text)[2] > width - size:  # shrink until the line fits
        size -= 1
        font = _font(size)
    band = Image.new("L", (width, round(size * 1.6)), 0)
    ImageDraw.Draw(band).text((size // 2, size // 4), text, fill=255, font=font)
    return np.asarray(band)


def caption_band(rows: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The top ``rows`` of a frame, darkened, with white text where ``mask`` covers them."""
    dark = (rows.astype(np.uint16) * CAPTION_SHADE) >> 8
    alpha = mask[:, :, None].astype(np.uint16)
    return (dark + ((255 - dark) * alpha + 127) // 255).astype(np.uint8)


# --- writing ---------------------------------------------------------------------------------


class Mp4Writer:
    """Pipes RGB frames to ffmpeg; the mp4 appears under its name only once complete."""

    def __init__(self, path: str | os.PathLike, width: int, height: int, fps: int):
        check_video_size(width, height)
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise ValueError(f"cannot write {self.path}: {self.path.parent} is not a folder")
        self.width, self.height, self.fps = width, height, fps
        self.frames = 0
        self._tmp = self.path.with_name(f".{self.path.name}.partial")
        self._proc: subprocess.Popen | None = None
        self._log: IO[bytes] | None = None

    def _start(self) -> subprocess.Popen:
        import imageio_ffmpeg

        cmd = [
            imageio_ffmpeg.get_ffmpeg_exe(),
            "-hide_banner", "-loglevel", "error", "-y",
            "-f", "rawvideo", "-pix_fmt", "rgb24",
            "-s", f"{self.width}x{self.height}", "-r", str(self.fps),
            "-i", "-", "-an", *FFMPEG_OUTPUT, str(self._tmp),
        ]  # fmt: skip
        # A file, not a pipe: nobody reads a pipe while frames go in, so a full one would hang.
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 (closed in _stop)
        return subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=self._log)

    def write(self, *chunks: np.ndarray) -> None:
        """Append one frame, given as row blocks (uint8, rows x width x 3) that stack to it."""
        if self._proc is None:
            self._proc = self._start()
        try:
            for chunk in chunks:
                self._proc.stdin.write(np.ascontiguousarray(chunk).data)  # type: ignore[union-attr]
        except BrokenPipeError:
            raise VideoError(f"ffmpeg stopped while writing {self.path}: {self._stop()}") from None
        self.frames += 1

    def _stop(self) -> str:
        """Close ffmpeg's input, wait for it; return its error output if it failed, else ''."""
        proc, self._proc = self._proc, None
        if proc is None:
            return ""
        with contextlib.suppress(BrokenPipeError):
            proc.stdin.close()  # type: ignore[union-attr]
        code = proc.wait()
        log, self._log = self._log, None
        if log is None:
            return ""
        log.seek(0)
        text = log.read().decode(errors="replace").strip()
        log.close()
        return "" if code == 0 else text or f"exit status {code}"

    def close(self) -> Path:
        """Finish the file and move it to its name; raise VideoError if ffmpeg failed."""
        if self.frames == 0:
            self.abort()
            raise VideoError(f"no frames to write to {self.path}")
        error = self._stop()
        if error or not self._tmp.is_file():
            self.abort()
            raise VideoError(f"ffmpeg failed to write {self.path}: {error}")
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Stop ffmpeg and delete the partial file."""
        if self._proc is not None:
            self._proc.kill()
        self._stop()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# --- recording -------------------------------------------------------------------------------


class FrameRecorder:
    """A move listener: renders captioned frames at ``fps`` ticks of sim time into a writer.

    Call :meth:`start` after ``reset`` (it takes the first frame), add the recorder to the grid
    wrapper's ``listeners``, and :meth:`finish` at the episode's end. The renderer is created at
    the first frame, in the process that renders, and freed by :meth:`close`.
    """

    def __init__(self, writer: Mp4Writer, camera: str = "top", caption: bool = True):
        self.writer, self.camera, self.caption = writer, camera, caption
        self.fps = writer.fps
        self.text = ""
        self._renderer: mujoco.Renderer | None = None
        self._camera: mujoco.MjvCamera | None = None
        self._frame = np.zeros((writer.height, writer.width, 3), dtype=np.uint8)
        self._pending: str | None = None  # caption of the rendered frame not yet written
        self._t0, self._next = 0.0, 0

    def _open(self, base: TreasureMazeEnv) -> mujoco.Renderer:
        import mujoco

        w, h = self.writer.width, self.writer.height
        vis = base.model.vis.global_
        vis.offwidth, vis.offheight = max(vis.offwidth, w), max(vis.offheight, h)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = base.model.camera(self.camera).id
        return mujoco.Renderer(base.model, h, w)

    def start(self, base: TreasureMazeEnv) -> None:
        """Begin an episode at the current sim time and take its first frame."""
        self.finish()
        self._t0, self._next = base.data.time, 0
        self(base)

    def __call__(self, base: TreasureMazeEnv) -> None:
        """Render the frames whose ticks the sim clock has reached since the last call."""
        due = frames_due(base.data.time - self._t0, self._next, self.fps)
        if due == 0:
            return
        self._flush()
        if self._renderer is None:
            self._renderer = self._open(base)
        self._renderer.update_scene(base.data, camera=self._camera)
        self._renderer.render(out=self._frame)
        for _ in range(due - 1):  # only when the caller skipped ticks: hold the picture
            self._emit(self.text)
        self._pending = self.text
        self._next += due

    def set_caption(self, text: str, last_frame: bool = False) -> None:
        """Caption the frames from now on; with ``last_frame``, the latest one as well."""
        self.text = text
        if last_frame and self._pending is not None:
            self._pending = text

    def _emit(self, text: str) -> None:
        if not (self.caption and text):
            self.writer.write(self._frame)
            return
        mask = caption_mask(text, self.writer.width, self.writer.height)
        rows = len(mask)
        self.writer.write(caption_band(self._frame[:rows], mask), self._frame[rows:])

    def _flush(self) -> None:
        if self._pending is not None:
            self._emit(self._pending)
            self._pending = None

    def finish(self) -> None:
        """Write the episode's last frame."""
        self._flush()

    def close(self) -> None:
        """Free the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# --- episodes --------------------------------------------------------------------------------


@dataclass(frozen=True)
class EpisodeStats:
    """What one recorded episode did."""

    moves: int
    episode_return: float
    sim_seconds: float
    frames: int
    outcome: str
    """How it ended: one of :data:`maze_mujoco.rollout.OUTCOMES`."""


@dataclass(frozen=True)
class VideoStats:
    """What :func:`write_episode_video` wrote."""

    path: Path
    width: int
    height: int
    fps: int
    camera: str
    episodes: tuple[EpisodeStats, ...] = field(default=())
    wall_seconds: float = 0.0

    @property
    def frames(self) -> int:
        return sum(e.frames for e in self.episodes)

    @property
    def sim_seconds(self) -> float:
        return sum(e.sim_seconds for e in self.episodes)


def grid_moves(env: gym.Env) -> GridMoves:
    """The :class:`GridMoves` wrapper inside ``env`` (e.g. under ``gym.make``'s wrappers)."""
    inner: gym.Env | None = env
    while inner is not None:
        if isinstance(inner, GridMoves):
            return inner
        inner = getattr(inner, "env", None)
    raise ValueError(
        f"video needs the physical grid env (TreasureMazeGrid-v0), got {type(env).__name__}"
    )


class VideoListener(Listener):
    """Films an episode of :func:`~maze_mujoco.rollout.run_episode` with a FrameRecorder.

    It hangs the recorder on the grid wrapper's controller updates for the episode and keeps
    the caption in step with the moves; :attr:`stats` holds what the episode left on film.
    """

    def __init__(self, recorder: FrameRecorder, episode: int = 1, episodes: int = 1):
        self.recorder, self.episode, self.episodes = recorder, episode, episodes
        self.stats: EpisodeStats | None = None
        self._grid: GridMoves | None = None
        self._t0 = 0.0
        self._frames0 = 0
        self._ret = 0.0

    def _caption(self, move: int, action: int | None, reward: float | None) -> str:
        return caption_text(move, action, reward, self._ret, self.episode, self.episodes)

    def on_reset(self, env: gym.Env, obs: np.ndarray, info: dict) -> None:
        grid = self._grid = grid_moves(env)
        self._t0, self._frames0, self._ret = grid.base.data.time, self.recorder.writer.frames, 0.0
        self.recorder.set_caption(self._caption(0, None, None))
        self.recorder.start(grid.base)
        grid.listeners.append(self.recorder)

    def on_decision(self, env: gym.Env, move: int, decision: Decision) -> None:
        self.recorder.set_caption(self._caption(move, decision.action, None))

    def on_step(self, env: gym.Env, move: int, step: Step, episode: Episode) -> None:
        self._ret = episode.ret
        self.recorder.set_caption(self._caption(move, step.action, step.reward), last_frame=True)

    def on_end(self, env: gym.Env, episode: Episode) -> None:
        grid = self._grid
        if grid is None:
            return
        if self.recorder in grid.listeners:
            grid.listeners.remove(self.recorder)
        if episode.outcome is None:  # cut off by an exception: the video is aborted anyway
            return
        self.recorder.finish()
        self.stats = EpisodeStats(
            moves=episode.moves,
            episode_return=episode.ret,
            sim_seconds=grid.base.data.time - self._t0,
            frames=self.recorder.writer.frames - self._frames0,
            outcome=episode.outcome,
        )


def write_episode_video(
    env_or_layout: gym.Env | Layout | str,
    actor: Actor | None,
    path: str | os.PathLike,
    *,
    camera: str = "top",
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    fps: int = DEFAULT_FPS,
    seed: int | None = 0,
    max_moves: int = MAX_EPISODE_MOVES,
    episodes: int = 1,
    caption: bool = True,
    options: dict | None = None,
    obs: str = "xy",
) -> VideoStats:
    """Render ``episodes`` episodes of ``actor`` (None: random moves) into one mp4 at ``path``.

    ``actor`` maps an observation to a move (or a :class:`~maze_mujoco.rollout.Decision`).
    ``env_or_layout`` is a grid env (``TreasureMazeGrid-v0``, wrapped or not; left open) or a
    layout to build one for (closed here), showing ``actor`` the observation ``obs``. ``seed``
    seeds the first reset and the random moves.
    """
    if episodes < 1 or max_moves < 1:
        raise ValueError(f"episodes and max_moves must be at least 1, got {episodes}, {max_moves}")
    check_camera(camera)
    check_video_size(width, height)
    owned = isinstance(env_or_layout, (Layout, str, os.PathLike))
    env = make_grid_env(load_layout(env_or_layout), obs=obs) if owned else env_or_layout  # type: ignore[arg-type]
    start = time.perf_counter()
    try:
        check_fps(fps, control_rate(grid_moves(env)))
        rng = np.random.default_rng(seed)
        actor = actor if actor is not None else epsilon_greedy(None, 1.0, rng)
        results = []
        with Mp4Writer(path, width, height, fps) as writer:
            recorder = FrameRecorder(writer, camera, caption)
            try:
                for i in range(episodes):
                    film = VideoListener(recorder, i + 1, episodes)
                    run_episode(env, actor, max_moves=max_moves, seed=seed if i == 0 else None,
                                options=options, listeners=[film])  # fmt: skip
                    assert film.stats is not None
                    results.append(film.stats)
            finally:
                recorder.close()
    finally:
        if owned:
            env.close()
    return VideoStats(
        path=Path(path),
        width=width,
        height=height,
        fps=fps,
        camera=camera,
        episodes=tuple(results),
        wall_seconds=time.perf_counter() - start,
    )


# --- reading back ----------------------------------------------------------------------------


def read_video(path: str | os.PathLike) -> tuple[dict, Iterator[np.ndarray]]:
    """The metadata of an mp4 and an iterator over its frames (uint8, height x width x 3)."""
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    return meta, (np.frombuffer(b, dtype=np.uint8).reshape(h, w, 3) for b in reader)


def frame_types(path: str | os.PathLike) -> str:
    """The picture type of every frame in decode order, e.g. ``"IPPP..."`` (B: a B-frame)."""
    import imageio_ffmpeg

    out = subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path),
         "-vf", "showinfo", "-f", "null", "-"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    return "".join(
        line.split(" type:")[1][0] for line in out.stderr.splitlines() if " type:" in line
    )
