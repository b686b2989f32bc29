"""``TreasureMaze-v0``: continuous wheel-velocity control of the robot on the physical maze.

Action: the two wheel speed commands ``(left, right)`` in ``[-1, 1]``, scaled to the actuators'
range (20 rad/s, 0.8 m/s at the rim). Each ``step`` holds them for ``frame_skip`` physics steps
(2 ms each, so 20 ms by default).

Observation (float64, shape ``(7,)``), all in the world frame, metres and radians; positions
are bounded by the maze's walls, velocities by ``MAX_SPEED`` and ``MAX_YAW_RATE``::

    0 x        position of the axle centre (east)
    1 y        position of the axle centre (north)
    2 cos(yaw) heading; yaw 0 faces east (+x), pi/2 faces north (+y)
    3 sin(yaw)
    4 vx       linear velocity, m/s
    5 vy
    6 yaw_rate rad/s, counter-clockwise positive

A MuJoCo warning that invalidates the simulation (divergence, NaN), or the robot tipping over,
truncates the episode with ``info["truncation_reason"]``; the next ``reset`` starts clean.

Reward: when the robot's centre enters the treasure cell, +10, or a trap cell, -10, and the
episode terminates; otherwise ``-0.1`` per second of sim time (``-0.002`` per 20 ms step), the
tutorial's per-move penalty spread over roughly one move's duration. ``info["cell"]`` is the
cell under the robot's centre.
"""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from maze_mujoco.layout import MOVE_REWARD, Cell, Layout, load_layout, start_cell
from maze_mujoco.scene import CAMERAS, ROBOT_BODY, WHEEL_ACTUATORS, build_model

FRAME_SKIP = 10
"""Physics steps per ``step`` of the continuous env (20 ms at the model's 2 ms timestep)."""

RESET_NOISE = 0.01
"""Scale of the uniform noise on the start pose: metres of position, ten times that in radians."""

MAX_SPEED = 5.0
MAX_YAW_RATE = 50.0
"""Bounds of the observed velocities (m/s, rad/s): far beyond what the motors can reach."""

UPRIGHT_COS = 0.9
"""The robot counts as upright while its up-axis is within ~25 degrees of vertical."""

Pose = tuple[float, float, float]

FAULTS: dict[str, str] = {
    "diverged": "the physics diverged (bad accelerations) and MuJoCo reset the simulation",
    "bad_qpos": "the physics produced invalid positions",
    "bad_qvel": "the physics produced invalid velocities",
    "bad_ctrl": "a wheel command was not a finite number",
    "contact_overflow": "the contact buffer overflowed",
    "constraint_overflow": "the constraint buffer overflowed",
    "non_finite": "the physics produced NaN or infinite state",
    "tipped_over": "the robot tipped over",
    "stuck": "the robot got stuck: it did not arrive at its setpoint in time",
}
"""Every way the physics can end an episode early: a short name (``info["fault"]``, the
episode's outcome label) and the sentence for a person (``info["truncation_reason"]``)."""

FAULT_WARNINGS: dict[int, str] = {
    int(mujoco.mjtWarning.mjWARN_BADQACC): "diverged",
    int(mujoco.mjtWarning.mjWARN_BADQPOS): "bad_qpos",
    int(mujoco.mjtWarning.mjWARN_BADQVEL): "bad_qvel",
    int(mujoco.mjtWarning.mjWARN_BADCTRL): "bad_ctrl",
    int(mujoco.mjtWarning.mjWARN_CONTACTFULL): "contact_overflow",
    int(mujoco.mjtWarning.mjWARN_CNSTRFULL): "constraint_overflow",
}
"""MuJoCo warnings after which the simulation no longer describes the robot, by fault name."""


def yaw_from_quat(w: float, x: float, y: float, z: float) -> float:
    """Heading of a body from its MuJoCo (w, x, y, z) orientation quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class TreasureMazeEnv(gym.Env):
    """The physical maze with continuous wheel commands; see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        layout: str | Layout = "seed",
        render_mode: str | None = None,
        frame_skip: int = FRAME_SKIP,
        reset_noise_scale: float = RESET_NOISE,
        camera: str = "top",
        width: int = 640,
        height: int = 480,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        if camera not in CAMERAS:
            raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")
        if frame_skip < 1:
            raise ValueError(f"frame_skip must be at least 1, got {frame_skip}")
        self.layout = load_layout(layout)
        self.render_mode = render_mode
        self.frame_skip = frame_skip
        self.reset_noise_scale = reset_noise_scale
        self.camera, self.width, self.height = camera, width, height

        self.model = build_model(self.layout)
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, height)
        self.data = mujoco.MjData(self.model)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.dt)}

        joint = self.model.body(ROBOT_BODY).jntadr[0]
        self.qpos_adr = int(self.model.jnt_qposadr[joint])
        """Where the robot's free joint (x, y, z, qw, qx, qy, qz) starts in ``data.qpos``."""
        self.qvel_adr = int(self.model.jnt_dofadr[joint])
        """Where its velocities (vx, vy, vz, wx, wy, wz) start in ``data.qvel``."""
        self.body = self.model.body(ROBOT_BODY).id
        """The robot body's id."""
        self._actuators = [self.model.actuator(name).id for name in WHEEL_ACTUATORS]
        self.max_wheel_speed = float(self.model.actuator_ctrlrange[self._actuators[0], 1])
        self._renderer: mujoco.Renderer | None = None

        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        half_w, half_h = self.layout.extent[0] / 2, self.layout.extent[1] / 2
        high = np.array([half_w, half_h, 1.0, 1.0, MAX_SPEED, MAX_SPEED, MAX_YAW_RATE])
        self._obs_high = high
        self.observation_space = spaces.Box(-high, high, dtype=np.float64)

    @property
    def dt(self) -> float:
        """Sim seconds per ``step``."""
        return self.model.opt.timestep * self.frame_skip

    # --- state ------------------------------------------------------------------------------

    def pose(self) -> Pose:
        """The robot's ``(x, y, yaw)`` in the world."""
        a = self.qpos_adr
        x, y, _, qw, qx, qy, qz = self.data.qpos[a : a + 7].tolist()
        return x, y, yaw_from_quat(qw, qx, qy, qz)

    def cell(self) -> Cell:
        """The cell under the robot's centre."""
        a = self.qpos_adr
        x, y = self.data.qpos[a : a + 2].tolist()
        return self.layout.world_to_cell(x, y)

    def upright(self) -> bool:
        """Whether the robot stands on its wheels (up-axis near vertical)."""
        return float(self.data.xmat[self.body, 8]) > UPRIGHT_COS

    def warning_counts(self) -> tuple[int, ...]:
        """How often each of :data:`FAULT_WARNINGS` has fired since the last reset."""
        return tuple(self.data.warning[w].number for w in FAULT_WARNINGS)

    def sim_fault(self, counts_before: tuple[int, ...]) -> str | None:
        """The :data:`FAULTS` name of why the simulation stopped being valid since
        ``counts_before``, or ``None``."""
        for (_, name), before, now in zip(
            FAULT_WARNINGS.items(), counts_before, self.warning_counts(), strict=True
        ):
            if now > before:
                return name
        if not np.all(np.isfinite(self.data.qpos)) or not np.all(np.isfinite(self.data.qvel)):
            return "non_finite"
        return None

    def fault(self, counts_before: tuple[int, ...]) -> str | None:
        """Why the episode cannot go on (a :data:`FAULTS` name): an invalid simulation or a
        robot on its side."""
        return self.sim_fault(counts_before) or (None if self.upright() else "tipped_over")

    def _obs(self) -> np.ndarray:
        x, y, yaw = self.pose()
        v = self.qvel_adr
        vx, vy, _, _, _, wz = self.data.qvel[v : v + 6].tolist()
        return np.array([x, y, math.cos(yaw), math.sin(yaw), vx, vy, wz])

    def place_robot(self, cell: Cell, yaw: float = 0.0) -> None:
        """Put the robot at rest on ``cell``'s centre, facing ``yaw``."""
        x, y = self.layout.cell_to_world(cell)
        a = self.qpos_adr
        z = self.model.body(ROBOT_BODY).pos[2]
        self.data.qpos[a : a + 7] = [x, y, z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        self.data.qvel[:] = 0.0
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    # --- gymnasium API -------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        cell = start_cell(self.layout, options)
        mujoco.mj_resetData(self.model, self.data)
        yaw = float((options or {}).get("yaw", 0.0))
        noise = self.reset_noise_scale
        dx, dy, dyaw = self.np_random.uniform(-noise, noise, size=3) * [1.0, 1.0, 10.0]
        self.place_robot(cell, yaw + dyaw)
        a = self.qpos_adr
        self.data.qpos[a : a + 2] += [dx, dy]
        mujoco.mj_forward(self.model, self.data)
        return self._obs(), {"cell": cell}

    def drive(self, command: np.ndarray | tuple[float, float], nstep: int) -> None:
        """Hold normalised wheel commands ``(left, right)`` for ``nstep`` physics steps."""
        left, right = command
        ctrl, top = self.data.ctrl, self.max_wheel_speed
        ctrl[self._actuators[0]] = min(max(left, -1.0), 1.0) * top
        ctrl[self._actuators[1]] = min(max(right, -1.0), 1.0) * top
        mujoco.mj_step(self.model, self.data, nstep)

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise ValueError(
                f"action must be two finite wheel commands (left, right) in [-1, 1], got {action!r}"
            )
        counts = self.warning_counts()
        self.drive(action, self.frame_skip)
        fault = self.fault(counts)
        cell = self.cell()
        reward, terminated = self.layout.outcome(cell)
        if not terminated or fault:
            reward, terminated = MOVE_REWARD * self.dt, False
        info = {"cell": cell, "upright": self.upright(), "sim_time": self.data.time}
        if fault:
            info["fault"], info["truncation_reason"] = fault, FAULTS[fault]
        obs = np.nan_to_num(np.clip(self._obs(), -self._obs_high, self._obs_high))
        return obs, reward, terminated, fault is not None, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self.render_camera(self.camera)

    def render_camera(self, camera: str) -> np.ndarray:
        """An RGB frame (uint8, height x width x 3) from the named camera."""
        if self._renderer is None:  # created lazily, in the process that renders
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        self._renderer.update_scene(self.data, camera=camera)
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
