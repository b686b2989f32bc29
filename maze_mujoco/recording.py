"""Rerun recordings of rollouts and training: ``rerun episode.rrd`` shows what the robot did.

A rollout recording holds the maze once (static), the robot as it drives on the ``sim_time``
timeline (one frame per controller update, 50 Hz of sim time), every decision on the ``move``
timeline, the greedy policy as one picture, and optionally JPEG frames of the top camera. A
training recording holds one row per episode of ``episodes.csv`` on the ``episode`` timeline.

Entity paths are stable; users script against them:

=============================  ==============================================================
``world``                      view coordinates (right-handed, z up, metres as in the MJCF)
``world/maze/...``             static: ``floor`` tiles, ``walls``, ``traps``, ``treasure``,
                               ``labels`` (the cell of each tile)
``world/robot``                the robot's pose, ``Transform3D`` on ``sim_time``
``world/robot/<geom>``         static: the robot's shape, read from the compiled model
``world/trajectory``           the path driven in finished moves; ``.../current``: this move
``world/setpoint``             the centre of the cell the current move drives to
``world/q_values``             four arrows from the robot's cell, longer for higher Q
``metrics/wheels/command``     wheel speed commands (rad/s), series left and right
``metrics/wheels/measured``    wheel speeds from the sensors (rad/s), series left and right
``metrics/move/...``           per move: ``action``, ``q`` (up, right, down, left),
                               ``epsilon``, ``cell`` (row, col), ``reward``, ``return``
``log/moves``                  per move: one readable line
``policy/...``                 static 2D map in cell units: ``cells`` coloured by value (max Q),
                               ``arrows`` for the greedy action; ``policy/robot`` per move
``camera/top``                 optional JPEG frames of the top camera on ``sim_time``
``metrics/train/...``          per episode: ``return``, ``loss``, ``epsilon``,
                               ``moves_per_second``, ``length``; ``log/episodes``
=============================  ==============================================================

Every row also carries the ``episode`` timeline; ``sim_time`` runs on across episodes so that a
recording of several episodes stays one steady timeline. This module is a leaf: nothing in the
package imports it except the CLI dispatcher and the trainer (lazily).
"""

from __future__ import annotations

import functools
import math
import os
import platform
import sys
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from maze_mujoco.env import TreasureMazeEnv
from maze_mujoco.grid import GridMoves, make_grid_env
from maze_mujoco.layout import (
    ACTION_DELTAS,
    ACTION_NAMES,
    CELL_SIZE,
    COLORS,
    MAX_EPISODE_MOVES,
    START,
    TRAP,
    TREASURE,
    WALL,
    Cell,
    Layout,
    load_layout,
)
from maze_mujoco.observations import CellObservation
from maze_mujoco.policy import q_table
from maze_mujoco.rollout import (
    Decision,
    Episode,
    Listener,
    QFunction,
    Step,
    epsilon_greedy,
    run_episode,
)
from maze_mujoco.scene import ROBOT_BODY, WHEEL_ACTUATORS

APPLICATION_ID = "maze_mujoco"
SIM_TIME, MOVE, EPISODE, TRAIN_MOVE, WALL_TIME = "sim_time", "move", "episode", "moves", "wall_time"

WORLD = "world"
MAZE = "world/maze"
ROBOT = "world/robot"
TRAJECTORY = "world/trajectory"
SETPOINT = "world/setpoint"
Q_ARROWS = "world/q_values"
WHEELS = "metrics/wheels"
MOVE_METRICS = "metrics/move"
TRAIN_METRICS = "metrics/train"
MOVE_LOG = "log/moves"
EPISODE_LOG = "log/episodes"
POLICY = "policy"
CAMERA = "camera/top"

WHEEL_SENSORS = ("left_wheel_speed", "right_wheel_speed")
TRAJECTORY_STRIDE = 5
"""Finished moves keep every 5th robot frame (10 Hz) in ``world/trajectory``."""
CAMERA_FPS = 10.0
"""Default rate of camera frames in sim time (rendering costs far more than physics)."""
CAMERA_SIZE = (320, 240)
JPEG_QUALITY = 85
MARKER_HEIGHT = 0.01
"""Height (m) at which setpoints, labels and Q arrows float above the floor."""
Q_ARROW_LENGTH = 0.4 * CELL_SIZE
"""Longest Q arrow in metres: the best action's."""
FLUSH_FRAMES = 500
"""Robot frames (10 s of sim time) buffered before they are sent to the file."""

# Value colours: a perceptually ordered ramp (dark purple -> teal -> yellow, like viridis).
VALUE_RAMP = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=np.float64
)


# --- small pure pieces -----------------------------------------------------------------------


def xyzw(wxyz: Iterable[float]) -> np.ndarray:
    """A MuJoCo ``(w, x, y, z)`` quaternion (or an ``(n, 4)`` array of them) as Rerun's xyzw."""
    q = np.asarray(wxyz, dtype=np.float64)
    return np.roll(q, -1, axis=-1)


def rgba8(color: Iterable[float]) -> list[int]:
    """An RGBA colour in ``[0, 1]`` as four bytes."""
    return [round(255 * c) for c in color]


def value_colors(values: np.ndarray) -> np.ndarray:
    """RGBA bytes ``(n, 4)`` for values, low (purple) to high (yellow) over their own range."""
    v = np.asarray(values, dtype=np.float64)
    lo, hi = (float(v.min()), float(v.max())) if v.size else (0.0, 0.0)
    s = np.full(v.shape, 0.5) if hi - lo < 1e-12 else (v - lo) / (hi - lo)
    pos = s * (len(VALUE_RAMP) - 1)
    i = np.clip(np.floor(pos).astype(int), 0, len(VALUE_RAMP) - 2)
    frac = (pos - i)[:, None]
    rgb = VALUE_RAMP[i] * (1 - frac) + VALUE_RAMP[i + 1] * frac
    return np.column_stack([np.round(rgb), np.full(len(v), 255)]).astype(np.uint8)


def moves_per_second(row: Mapping[str, Any], previous: Mapping[str, Any] | None) -> float:
    """Training moves per wall second between two rows of the episode log (nan if unknown)."""
    moves, wall = float(row["moves"]), float(row["wall_seconds"])
    if previous is not None:
        moves -= float(previous["moves"])
        wall -= float(previous["wall_seconds"])
    return moves / wall if wall > 0 else math.nan


@functools.cache
def package_versions() -> dict[str, str]:
    """Versions of Python and the packages that shape a recording (rerun-sdk above all)."""
    import gymnasium

    import maze_mujoco

    versions = {
        "python": platform.python_version(),
        "maze-mujoco": maze_mujoco.__version__,
        "rerun-sdk": rr.__version__,
        "mujoco": mujoco.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
    }
    torch = sys.modules.get("torch")  # only if the caller uses it: importing torch is slow
    if torch is not None:
        versions["torch"] = torch.__version__
    return versions


def flat_values(values: Mapping[str, Any], prefix: str = "") -> dict[str, str | int | float | bool]:
    """A nested mapping as ``{"a.b": scalar}``: other values become text, None is dropped."""
    out: dict[str, str | int | float | bool] = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flat_values(value, prefix=f"{name}."))
        elif isinstance(value, bool | int | float | str):
            out[name] = value
        elif value is not None:
            out[name] = str(value)
    return out


# --- the file ------------------------------------------------------------------------------


class RrdFile:
    """A recording stream that writes straight to a file: a temp name, renamed on close."""

    def __init__(
        self,
        path: str | os.PathLike,
        blueprint: rrb.Blueprint,
        name: str,
        flush_seconds: float | None = None,
    ):
        """``flush_seconds``: the SDK's batching tick (Rerun's default, 0.2 s, if None)."""
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise ValueError(f"cannot write {self.path}: {self.path.parent} is not a folder")
        self.tmp = self.path.with_name(self.path.name + ".partial")
        batcher = None if flush_seconds is None else rr.ChunkBatcherConfig(flush_tick=flush_seconds)
        self.rec = rr.RecordingStream(
            APPLICATION_ID, recording_id=str(uuid.uuid4()), batcher_config=batcher
        )
        self.rec.set_log_time_enabled(False)  # the timelines that matter are set explicitly
        try:
            self.rec.save(self.tmp, default_blueprint=blueprint)
        except RuntimeError as err:  # rerun reports a file it cannot create as RuntimeError
            raise ValueError(f"cannot write {self.path}: {err}") from None
        self.rec.send_recording_name(name)
        self.closed = False

    def send_properties(self, groups: Mapping[str, Mapping[str, Any]]) -> None:
        """Recording properties, one group per key (``config``, ``versions``, ...)."""
        for group, values in groups.items():
            flat = flat_values(values)
            if flat:
                self.rec.send_property(group, rr.AnyValues(**flat))

    def close(self, keep: bool = True) -> Path:
        """Flush, close the sink and move the file into place (or delete it if not ``keep``)."""
        if not self.closed:
            self.closed = True
            self.rec.flush()
            self.rec.disconnect()
            if keep:
                os.replace(self.tmp, self.path)
            else:
                self.tmp.unlink(missing_ok=True)
        return self.path


# --- the world -----------------------------------------------------------------------------


def _geoms(model: mujoco.MjModel, prefix: str) -> list[int]:
    return [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == 0 and (model.geom(g).name or "").startswith(prefix)
    ]


def _log_geoms(
    rec: rr.RecordingStream,
    path: str,
    model: mujoco.MjModel,
    ids: list[int],
    pos: np.ndarray,
    quat: np.ndarray,
    labels: list[str] | None = None,
) -> None:
    """Log MuJoCo box, cylinder and sphere geoms at ``pos``/``quat`` (wxyz) as static shapes."""
    kinds = {
        int(mujoco.mjtGeom.mjGEOM_BOX): "box",
        int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
        int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    }
    by_kind: dict[str, list[int]] = {}
    for i, g in enumerate(ids):
        kind = kinds.get(int(model.geom_type[g]))
        if kind is not None:
            by_kind.setdefault(kind, []).append(i)
    for kind, idx in by_kind.items():
        gs = [ids[i] for i in idx]
        size = model.geom_size[gs]
        common = {
            "centers": pos[idx],
            "quaternions": xyzw(quat[idx]),
            "colors": [rgba8(model.geom_rgba[g]) for g in gs],
            "fill_mode": rr.components.FillMode.Solid,
        }
        if labels is not None:
            common["labels"] = [labels[i] for i in idx]
        sub = path if len(by_kind) == 1 else f"{path}/{kind}"
        if kind == "box":
            rec.log(sub, rr.Boxes3D(half_sizes=size, **common), static=True)
        elif kind == "cylinder":
            rec.log(
                sub, rr.Cylinders3D(radii=size[:, 0], lengths=2 * size[:, 1], **common), static=True
            )
        else:
            rec.log(
                sub,
                rr.Ellipsoids3D(half_sizes=np.repeat(size[:, :1], 3, axis=1), **common),
                static=True,
            )


def log_maze(rec: rr.RecordingStream, layout: Layout, model: mujoco.MjModel) -> None:
    """The static world: view coordinates, floor tiles, walls, traps, treasure and cell labels.

    Geometry is read from the compiled scene, so it sits exactly where the MJCF puts it.
    """
    rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for part, prefix in (
        ("floor", "tile_"),
        ("walls", "wall_"),
        ("traps", "trap_"),
        ("treasure", "treasure"),
    ):
        ids = _geoms(model, prefix)
        if ids:
            _log_geoms(rec, f"{MAZE}/{part}", model, ids, model.geom_pos[ids], model.geom_quat[ids])
    kinds = {START: "start", TREASURE: "treasure", TRAP: "trap"}
    cells = [
        (r, c)
        for r in range(layout.n_rows)
        for c in range(layout.n_cols)
        if layout.char((r, c)) != WALL
    ]
    rec.log(
        f"{MAZE}/labels",
        rr.Points3D(
            [(*layout.cell_to_world(cell), MARKER_HEIGHT) for cell in cells],
            radii=0.005,
            colors=[rgba8(COLORS[layout.char(cell)]) for cell in cells],
            labels=[f"{r},{c} {kinds.get(layout.char((r, c)), '')}".strip() for r, c in cells],
        ),
        static=True,
    )


def log_robot_shape(rec: rr.RecordingStream, model: mujoco.MjModel) -> None:
    """The robot's chassis, wheels, nose and casters under ``world/robot``, in its body frame.

    The geoms' poses come from ``mj_kinematics`` with the robot's free joint at the origin,
    unrotated: there the world frame is the robot's own.
    """
    root = model.body(ROBOT_BODY).id
    data = mujoco.MjData(model)
    adr = int(model.jnt_qposadr[model.body(ROBOT_BODY).jntadr[0]])
    data.qpos[adr : adr + 7] = [0, 0, 0, 1, 0, 0, 0]
    mujoco.mj_kinematics(model, data)
    for g in range(model.ngeom):
        if int(model.body_rootid[model.geom_bodyid[g]]) != root:
            continue
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.geom_xmat[g])
        name = model.geom(g).name or f"geom_{g}"
        _log_geoms(rec, f"{ROBOT}/{name}", model, [g], data.geom_xpos[[g]], quat[None])


def map_point(cell: Cell) -> tuple[float, float]:
    """A cell's centre on the 2D policy map: ``x`` is the column, ``y`` the row (down)."""
    return cell[1] + 0.5, cell[0] + 0.5


def log_map(
    rec: rr.RecordingStream,
    layout: Layout,
    values: Mapping[Cell, float] | None = None,
    static: bool = True,
) -> None:
    """The maze as a 2D map, one pixel per cell, free cells coloured by ``values`` if given."""
    img = np.array([[rgba8(COLORS[ch]) for ch in row] for row in layout.grid], dtype=np.uint8)
    names = {START: "start", TRAP: "trap", TREASURE: "treasure"}
    cells = [(r, c) for r in range(layout.n_rows) for c in range(layout.n_cols)]
    labels = [names.get(layout.char(cell), "") for cell in cells]
    if values:
        keys = list(values)
        for cell, color in zip(
            keys, value_colors(np.array([values[k] for k in keys])), strict=True
        ):
            img[cell] = color
        labels = [
            f"{values[cell]:+.2f}" if cell in values else label
            for cell, label in zip(cells, labels, strict=True)
        ]
    rec.log(
        f"{POLICY}/cells",
        rr.Image(img, magnification_filter="Nearest", draw_order=0.0),
        static=static,
    )
    rec.log(
        f"{POLICY}/grid",
        rr.Boxes2D(
            centers=[map_point(cell) for cell in cells],
            half_sizes=[(0.5, 0.5)] * len(cells),
            colors=[40, 40, 40, 255],
            draw_order=1.0,
        ),
        static=static,
    )
    # Values show on hover (colour already encodes them; drawn, they hide the arrows). The
    # viewer puts a label just below its point: anchor each near the top of its cell.
    rec.log(
        f"{POLICY}/labels",
        rr.Points2D(
            [(x, y - 0.32) for x, y in (map_point(cell) for cell in cells)],
            radii=0.001,
            colors=[255, 255, 255, 255],
            labels=labels,
            show_labels=False,
            draw_order=3.0,
        ),
        static=static,
    )


def log_policy(
    rec: rr.RecordingStream,
    layout: Layout,
    q_function: QFunction,
    static: bool = True,
    obs: str = "xy",
) -> dict[Cell, np.ndarray]:
    """The greedy policy as one picture: free cells coloured by value (max Q), greedy arrows.

    ``obs`` is what ``q_function`` sees of a cell (:mod:`maze_mujoco.observations`).
    """
    table = q_table(q_function, layout, CellObservation(layout, obs))
    cells = list(table)
    q = np.stack([table[c] for c in cells])
    log_map(rec, layout, dict(zip(cells, q.max(axis=1).tolist(), strict=True)), static=static)
    rec.log(
        f"{POLICY}/arrows",
        rr.Arrows2D(
            origins=[map_point(cell) for cell in cells],
            vectors=[(0.35 * ACTION_DELTAS[a][1], 0.35 * ACTION_DELTAS[a][0]) for a in q.argmax(1)],
            colors=[255, 255, 255, 255],
            radii=0.04,
            draw_order=2.0,
        ),
        static=static,
    )
    return table


def maze_eye(layout: Layout) -> rrb.EyeControls3D:
    """A 3D eye south of the maze and high above it, so no wall hides a cell."""
    width, height = layout.extent
    size = max(width, height)
    return rrb.EyeControls3D(
        position=[0.0, -0.45 * height - 0.35 * size, 1.1 * size],
        look_target=[0.0, -0.05 * height, 0.0],
        eye_up=[0.0, 0.0, 1.0],
    )


def rollout_blueprint(layout: Layout, camera: bool = False) -> rrb.Blueprint:
    """The default layout: the 3D maze, the policy map, per-move and wheel time series."""
    right = [rrb.Spatial2DView(origin=POLICY, name="policy (value = max Q)")]
    if camera:
        right.append(rrb.Spatial2DView(origin=CAMERA, name="top camera"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin=WORLD, name="maze", eye_controls=maze_eye(layout)),
                rrb.TextLogView(origin=MOVE_LOG, name="moves"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                *right,
                rrb.TimeSeriesView(origin=f"{MOVE_METRICS}/q", name="Q-values"),
                rrb.TimeSeriesView(
                    contents=[f"{MOVE_METRICS}/reward", f"{MOVE_METRICS}/return"],
                    name="reward and return",
                ),
                rrb.TimeSeriesView(origin=WHEELS, name="wheel speeds (rad/s)"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=SIM_TIME),
        collapse_panels=False,
    )


# --- rollouts ------------------------------------------------------------------------------


@dataclass
class RecordingStats:
    """What a recording holds: per episode its return and moves, and the row counts."""

    path: Path
    returns: list[float] = field(default_factory=list)
    moves: list[int] = field(default_factory=list)
    outcomes: list[str] = field(default_factory=list)
    frames: int = 0
    camera_frames: int = 0


class EpisodeRecorder(Listener):
    """Records a grid env's episodes: robot frames from the controller, decisions per move.

    A :class:`~maze_mujoco.rollout.Listener` of :func:`~maze_mujoco.rollout.run_episode`: the
    reset begins an episode, each decision and step becomes a row, the end flushes. The robot's
    frames come from the grid wrapper's controller updates (:meth:`on_update`). Rows are
    buffered and sent in columns (a few calls per :data:`FLUSH_FRAMES` frames rather than
    several per frame), so recording costs little next to the physics.
    """

    def __init__(self, rec: rr.RecordingStream, env: GridMoves, camera_fps: float | None = None):
        self.rec, self.env = rec, env
        self.base: TreasureMazeEnv = env.base
        self.layout = env.layout
        model = self.base.model
        self._qa = self.base.qpos_adr
        self._actuators = [model.actuator(n).id for n in WHEEL_ACTUATORS]
        self._sensors = [int(model.sensor_adr[model.sensor(n).id]) for n in WHEEL_SENSORS]
        self.camera_dt = 1.0 / camera_fps if camera_fps else None
        self.episode, self.move, self.offset = -1, 0, 0.0
        self.frames = self.camera_frames = 0
        self._frames: list[list[float]] = []
        self._strips: list[tuple[float, int, np.ndarray]] = []
        self._decisions: list[tuple[float, int, int, float, np.ndarray | None, Cell, Cell]] = []
        self._outcomes: list[tuple[float, int, Cell, float, float, str, np.ndarray]] = []
        self._move_path: list[list[float]] = []
        self._path: list[list[float]] = []
        self._next_camera = 0.0
        self._return = self._episode_end = 0.0
        self._decision: tuple[Cell, int, np.ndarray | None, float, bool] | None = None
        env.listeners.append(self.on_update)
        for path, names in (
            (f"{WHEELS}/command", ["left", "right"]),
            (f"{WHEELS}/measured", ["left", "right"]),
            (f"{MOVE_METRICS}/q", list(ACTION_NAMES)),
            (f"{MOVE_METRICS}/cell", ["row", "col"]),
        ):
            rec.log(path, rr.SeriesLines(names=names), static=True)
        rec.log(
            f"{MOVE_METRICS}/action",
            rr.SeriesPoints(names="0 up 1 right 2 down 3 left"),
            static=True,
        )
        rec.log(SETPOINT, rr.Points3D.from_fields(radii=0.03, colors=[255, 255, 255]), static=True)
        rec.log(
            f"{POLICY}/robot",
            rr.Points2D.from_fields(radii=0.2, colors=rgba8(COLORS["robot"]), draw_order=3.0),
            static=True,
        )
        rec.log(
            TRAJECTORY,
            rr.LineStrips3D.from_fields(colors=rgba8(COLORS["robot"]), radii=0.006),
            static=True,
        )
        rec.log(
            f"{TRAJECTORY}/current",
            rr.LineStrips3D.from_fields(colors=rgba8(COLORS["robot"]), radii=0.006),
            static=True,
        )
        rec.log(Q_ARROWS, rr.Arrows3D.from_fields(radii=0.008), static=True)

    def on_reset(self, env, obs: np.ndarray, info: dict[str, Any]) -> None:
        self.begin_episode(self.episode + 1)

    def on_decision(self, env, move: int, decision: Decision) -> None:
        self.before_move(decision.action, decision.q, decision.epsilon, decision.explored)

    def on_step(self, env, move: int, step: Step, episode: Episode) -> None:
        self.after_move(step.reward, step.info)

    def on_end(self, env, episode: Episode) -> None:
        self.end_episode()

    def detach(self) -> None:
        """Stop listening to the env."""
        if self.on_update in self.env.listeners:
            self.env.listeners.remove(self.on_update)

    def _now(self) -> float:
        return self.offset + self.base.data.time

    def on_update(self, base: TreasureMazeEnv) -> None:
        """Listener: buffer one robot frame, and every few frames the trail of this move."""
        d = base.data
        qpos, ctrl, sens = d.qpos, d.ctrl, d.sensordata
        a, (la, ra), (ls, rs) = self._qa, self._actuators, self._sensors
        t = self.offset + d.time
        pose = qpos[a : a + 7].tolist()
        self._frames.append([t, self.move, *pose, ctrl[la], ctrl[ra], sens[ls], sens[rs]])
        self._move_path.append(pose[:3])
        if len(self._move_path) % TRAJECTORY_STRIDE == 1:
            self._strips.append((t, self.move, np.array(self._move_path)))
        if self.camera_dt is not None and d.time + 1e-9 >= self._next_camera:
            self._next_camera += self.camera_dt
            self.rec.set_time(SIM_TIME, duration=t)
            self.rec.set_time(MOVE, sequence=self.move)
            self.rec.set_time(EPISODE, sequence=self.episode)
            frame = base.render_camera("top")
            self.rec.log(CAMERA, rr.Image(frame).compress(jpeg_quality=JPEG_QUALITY))
            self.camera_frames += 1

    def begin_episode(self, episode: int) -> None:
        """Start episode ``episode`` on the env just reset: sim time runs on, the trail clears."""
        self.flush()
        if self.episode >= 0:  # one controller period after the last episode's end
            self.offset += self._episode_end + self.env.control_dt
        self.episode, self._return, self._path = episode, 0.0, []
        self._next_camera = 0.0
        self.rec.set_time(SIM_TIME, duration=self._now())
        self.rec.set_time(MOVE, sequence=self.move)
        self.rec.set_time(EPISODE, sequence=episode)
        self.rec.log(TRAJECTORY, rr.Clear(recursive=True))
        self.on_update(self.base)  # the start pose
        self._move_path = []

    def before_move(
        self, action: int, q: np.ndarray | None, epsilon: float, explored: bool
    ) -> None:
        """Note the decision at the move's start: the action, its setpoint, Q-values, epsilon."""
        cell = self.env.cell
        target = self.layout.move(cell, action)  # the wrapper's own rule: the move's setpoint
        q = None if q is None else np.asarray(q, dtype=np.float64)
        self._decisions.append((self._now(), self.move, action, epsilon, q, cell, target))
        self._decision = (cell, action, q, epsilon, explored)
        self._move_path = []

    def after_move(self, reward: float, info: Mapping[str, Any]) -> None:
        """Note the move's outcome: the cell reached, the reward, the return so far."""
        assert self._decision is not None, "after_move() needs before_move() first"
        start, action, q, epsilon, explored = self._decision
        self._episode_end = self.base.data.time
        self._return += float(reward)
        cell = tuple(info["cell"])
        if self._move_path:
            self._path.extend(self._move_path[::TRAJECTORY_STRIDE])
            self._path.append(self._move_path[-1])
        how = "random" if explored or q is None else "greedy"
        qtext = (
            ""
            if q is None
            else " Q " + " ".join(f"{n[0]}{v:+.2f}" for n, v in zip(ACTION_NAMES, q, strict=True))
        )
        text = (
            f"ep {self.episode} move {self.move}: {start} {ACTION_NAMES[action]} ({how}, "
            f"eps {epsilon:.2f}) -> {cell} reward {reward:+.1f} return {self._return:+.1f}{qtext}"
        )
        path = np.array(self._path) if self._path else np.zeros((0, 3))
        self._outcomes.append(
            (self._now(), self.move, cell, float(reward), self._return, text, path)
        )
        self.move += 1
        if len(self._frames) >= FLUSH_FRAMES:
            self.flush()

    def end_episode(self) -> None:
        """Send what the episode left in the buffers."""
        self.flush()

    def _indexes(self, times: Iterable[float], moves: Iterable[int]) -> list[rr.TimeColumn]:
        moves = np.asarray(list(moves), dtype=np.int64)
        return [
            rr.TimeColumn(SIM_TIME, duration=np.asarray(list(times), dtype=np.float64)),
            rr.TimeColumn(MOVE, sequence=moves),
            rr.TimeColumn(EPISODE, sequence=np.full(len(moves), self.episode)),
        ]

    def flush(self) -> None:
        """Send the buffered frames, trails, decisions and outcomes as columns."""
        rec, layout = self.rec, self.layout
        if self._frames:
            b = np.array(self._frames)
            idx = self._indexes(b[:, 0], b[:, 1].astype(np.int64))
            rec.send_columns(
                ROBOT,
                idx,
                rr.Transform3D.columns(translation=b[:, 2:5], quaternion=xyzw(b[:, 5:9])),
            )
            rec.send_columns(f"{WHEELS}/command", idx, rr.Scalars.columns(scalars=b[:, 9:11]))
            rec.send_columns(f"{WHEELS}/measured", idx, rr.Scalars.columns(scalars=b[:, 11:13]))
            self.frames += len(b)
        if self._strips:
            t, m, strips = zip(*self._strips, strict=True)
            rec.send_columns(
                f"{TRAJECTORY}/current",
                self._indexes(t, m),
                rr.LineStrips3D.columns(strips=list(strips)),
            )
        if self._decisions:
            t, m, action, eps, q, cell, target = zip(*self._decisions, strict=True)
            idx = self._indexes(t, m)
            rec.send_columns(f"{MOVE_METRICS}/action", idx, rr.Scalars.columns(scalars=action))
            rec.send_columns(f"{MOVE_METRICS}/epsilon", idx, rr.Scalars.columns(scalars=eps))
            rec.send_columns(
                SETPOINT,
                idx,
                rr.Points3D.columns(
                    positions=[(*layout.cell_to_world(c), MARKER_HEIGHT) for c in target],
                    labels=[f"setpoint {r},{c}" for r, c in target],
                ),
            )
            rec.send_columns(
                f"{POLICY}/robot", idx, rr.Points2D.columns(positions=[map_point(c) for c in cell])
            )
            if q[0] is not None:
                self._send_q(idx, np.stack(q), cell, action)
        if self._outcomes:
            t, m, cell, reward, ret, text, path = zip(*self._outcomes, strict=True)
            idx = self._indexes(t, m)
            rec.send_columns(
                f"{MOVE_METRICS}/cell",
                idx,
                rr.Scalars.columns(scalars=np.array(cell, dtype=np.float64)),
            )
            rec.send_columns(f"{MOVE_METRICS}/reward", idx, rr.Scalars.columns(scalars=reward))
            rec.send_columns(f"{MOVE_METRICS}/return", idx, rr.Scalars.columns(scalars=ret))
            rec.send_columns(MOVE_LOG, idx, rr.TextLog.columns(text=text))
            rec.send_columns(TRAJECTORY, idx, rr.LineStrips3D.columns(strips=list(path)))
        self._frames, self._strips, self._decisions, self._outcomes = [], [], [], []

    def _send_q(
        self,
        idx: list[rr.TimeColumn],
        q: np.ndarray,
        cells: tuple[Cell, ...],
        actions: tuple[int, ...],
    ) -> None:
        """Q-values per move as a 4-series scalar and as four arrows from the robot's cell."""
        self.rec.send_columns(f"{MOVE_METRICS}/q", idx, rr.Scalars.columns(scalars=q))
        lo, hi = q.min(axis=1, keepdims=True), q.max(axis=1, keepdims=True)
        span = np.where(hi - lo < 1e-12, 1.0, hi - lo)
        share = np.where(hi - lo < 1e-12, 1.0, 0.25 + 0.75 * (q - lo) / span)
        deltas = np.array(ACTION_DELTAS, dtype=np.float64)  # (row, col) per action
        vectors = np.zeros((len(q), 4, 3))
        vectors[..., 0] = Q_ARROW_LENGTH * share * deltas[:, 1]
        vectors[..., 1] = -Q_ARROW_LENGTH * share * deltas[:, 0]
        origins = np.repeat(
            [[(*self.layout.cell_to_world(c), MARKER_HEIGHT)] for c in cells], 4, axis=1
        )
        colors = np.where(
            (np.arange(4)[None, :] == np.array(actions)[:, None])[..., None],
            np.array([255, 200, 0, 255]),
            np.array([200, 200, 200, 255]),
        ).astype(np.uint8)
        labels = [f"{ACTION_NAMES[a]} {v:+.2f}" for row in q for a, v in enumerate(row)]
        self.rec.send_columns(
            Q_ARROWS,
            idx,
            rr.Arrows3D.columns(
                origins=origins.reshape(-1, 3),
                vectors=vectors.reshape(-1, 3),
                colors=colors.reshape(-1, 4),
                labels=labels,
            ).partition([4] * len(q)),
        )


def record_episodes(
    layout: str | Layout,
    q_function: QFunction | None,
    path: str | os.PathLike,
    *,
    episodes: int = 1,
    seed: int = 0,
    epsilon: float = 0.0,
    camera_frames: bool = False,
    camera_fps: float = CAMERA_FPS,
    max_moves: int = MAX_EPISODE_MOVES,
    properties: Mapping[str, Mapping[str, Any]] | None = None,
    obs: str = "xy",
) -> RecordingStats:
    """Run ``episodes`` physical episodes from the start and record them to the ``.rrd`` ``path``.

    ``q_function`` picks the greedy move (epsilon-greedy with ``epsilon``); ``None`` moves at
    random and logs no Q-values. ``properties`` adds recording property groups such as
    ``{"config": asdict(cfg)}``; the rollout settings and package versions are always added.
    ``obs`` is what ``q_function`` sees (:mod:`maze_mujoco.observations`).
    """
    layout = load_layout(layout)
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
    if max_moves < 1:
        raise ValueError(f"max_moves must be at least 1, got {max_moves}")
    if not camera_fps > 0:
        raise ValueError(f"camera_fps must be positive, got {camera_fps}")
    size = dict(zip(("width", "height"), CAMERA_SIZE, strict=True)) if camera_frames else {}
    env = make_grid_env(layout, obs=obs, **size)
    out = RrdFile(path, rollout_blueprint(layout, camera_frames), f"{layout.name} rollout")
    stats = RecordingStats(path=out.path)
    keep = False
    try:
        rollout = {
            "layout": layout.name,
            "grid": "/".join(layout.grid),
            "seed": seed,
            "episodes": episodes,
            "epsilon": epsilon,
            "max_moves": max_moves,
            "policy": "q_function" if q_function is not None else "random",
            "camera_fps": camera_fps if camera_frames else 0.0,
        }
        out.send_properties(
            {"rollout": rollout, "versions": package_versions(), **(properties or {})}
        )
        rec = out.rec
        log_maze(rec, layout, env.base.model)
        log_robot_shape(rec, env.base.model)
        if q_function is None:
            log_map(rec, layout)
        else:
            log_policy(rec, layout, q_function, obs=obs)
        recorder = EpisodeRecorder(rec, env, camera_fps if camera_frames else None)
        rng = np.random.default_rng(seed)
        actor = epsilon_greedy(q_function, epsilon, rng)
        for k in range(episodes):
            episode = run_episode(env, actor, max_moves=max_moves, seed=seed if k == 0 else None,
                                  listeners=[recorder])  # fmt: skip
            stats.returns.append(episode.ret)
            stats.moves.append(episode.moves)
            stats.outcomes.append(str(episode.outcome))
        recorder.detach()
        stats.frames, stats.camera_frames = recorder.frames, recorder.camera_frames
        out.send_properties(
            {
                "result": {
                    "returns": [round(r, 3) for r in stats.returns],
                    "moves": stats.moves,
                    "outcomes": stats.outcomes,
                    "frames": stats.frames,
                }
            }
        )
        keep = True
    finally:
        out.close(keep=keep)
        env.close()
    return stats


# --- training ------------------------------------------------------------------------------


def training_blueprint() -> rrb.Blueprint:
    """The default layout of a training recording: its curves, the policy map, the episode log."""
    m = TRAIN_METRICS
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Grid(
                rrb.TimeSeriesView(origin=f"{m}/return", name="episode return"),
                rrb.TimeSeriesView(origin=f"{m}/loss", name="TD loss"),
                rrb.TimeSeriesView(origin=f"{m}/epsilon", name="epsilon"),
                rrb.TimeSeriesView(origin=f"{m}/moves_per_second", name="moves per second"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin=POLICY, name="policy (value = max Q)"),
                rrb.TextLogView(origin=EPISODE_LOG, name="episodes"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=EPISODE),
    )


class TrainingRecorder:
    """Writes training curves straight to an ``.rrd`` file, one row per episode (flat memory).

    Fed live (a row per episode as training runs), chunks are cut every :attr:`FLUSH_SECONDS`
    rather than every 0.2 s (Rerun's default tick). The file sink keeps a manifest entry per
    chunk in memory until it writes the file's footer, and each tick cuts one chunk per entity,
    however few rows it holds. At 0.2 s a live physical training run grew about 2 MiB per 1,000
    moves (and wrote a file 6 times larger); at 10 s there are 50 times fewer chunks and the
    growth is lost in the noise (``benchmarks/soak.py``). Fed all at once (:func:`record_training`)
    chunks are cut by size, so the tick makes no difference.
    """

    SERIES = ("return", "loss", "epsilon", "length")
    FLUSH_SECONDS = 10.0
    """Rerun batching tick: a live viewer of the file sees new episodes at most this late."""

    def __init__(
        self, path: str | os.PathLike, properties: Mapping[str, Mapping[str, Any]] | None = None
    ):
        self.file = RrdFile(path, training_blueprint(), "training", self.FLUSH_SECONDS)
        self.file.send_properties({"versions": dict(package_versions()), **(properties or {})})
        self.rec = self.file.rec
        self._previous: Mapping[str, Any] | None = None
        self.rows = 0

    def _time(self, row: Mapping[str, Any]) -> None:
        self.rec.set_time(EPISODE, sequence=int(row["episode"]))
        self.rec.set_time(TRAIN_MOVE, sequence=int(row["moves"]))
        if "wall_seconds" in row:
            self.rec.set_time(WALL_TIME, duration=float(row["wall_seconds"]))

    def log_episode(self, row: Mapping[str, Any]) -> None:
        """One episode of the trainer's log: ``episode``, ``moves``, ``return``, ``loss``, ...

        ``moves`` is the cumulative move count; missing or nan values are left out.
        """
        self._time(row)
        for name in self.SERIES:
            value = row.get(name)
            if isinstance(value, int | float) and math.isfinite(value):
                self.rec.log(f"{TRAIN_METRICS}/{name}", rr.Scalars(float(value)))
        if "wall_seconds" in row:
            rate = moves_per_second(row, self._previous)
            if math.isfinite(rate):
                self.rec.log(f"{TRAIN_METRICS}/moves_per_second", rr.Scalars(rate))
        words = [f"{k} {row[k]}" for k in ("outcome", "status") if k in row]
        self.rec.log(
            EPISODE_LOG,
            rr.TextLog(
                f"episode {row['episode']} ({row['moves']} moves): return {row.get('return')} "
                + ", ".join(words)
            ),
        )
        self._previous = row
        self.rows += 1

    def log_policy(
        self, row: Mapping[str, Any], layout: Layout, q_function: QFunction, obs: str = "xy"
    ) -> None:
        """A snapshot of the greedy policy map at ``row``'s episode (``obs``: what it sees)."""
        self._time(row)
        log_policy(self.rec, layout, q_function, static=False, obs=obs)

    def close(self, keep: bool = True) -> Path:
        """Finish the file and move it into place."""
        return self.file.close(keep=keep)

    def __enter__(self) -> TrainingRecorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(keep=exc_type is None)


def record_training(
    path: str | os.PathLike,
    episode_rows: Iterable[Mapping[str, Any]],
    *,
    properties: Mapping[str, Mapping[str, Any]] | None = None,
    layout: Layout | None = None,
    q_function: QFunction | None = None,
    obs: str = "xy",
) -> Path:
    """Write the training curves of ``episode_rows`` (e.g. :func:`read_episode_log`) to ``path``.

    With ``layout`` and ``q_function`` the final policy map is added at the last episode.
    """
    with TrainingRecorder(path, properties) as recorder:
        last = None
        for row in episode_rows:
            recorder.log_episode(row)
            last = row
        if last is not None and layout is not None and q_function is not None:
            recorder.log_policy(last, layout, q_function, obs)
    return Path(path)
