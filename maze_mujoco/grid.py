"""``TreasureMazeGrid-v0``: four discrete moves driven on the physical robot.

:class:`GridMoves` wraps the continuous env. A move picks a setpoint, the centre of the
neighbouring cell (or of the current cell when the move is blocked by the grid's edge or a
``#`` wall, as the tutorial's grid keeps the robot in place); a closed-loop controller drives the
wheels there, reversing rather than turning round when the setpoint is behind; the physics runs
until the robot has arrived and settled, or a timeout; the final pose snaps to the cell under
the robot. The DQN sees the cell (normalised, or another kind from :mod:`maze_mujoco.observations`),
exactly as in the ideal grid world.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
from gymnasium import spaces

from maze_mujoco.env import FAULTS, TreasureMazeEnv, yaw_from_quat
from maze_mujoco.layout import ACTION_NAMES, Layout, check_action, reward_terms
from maze_mujoco.observations import CellObservation


@dataclass(frozen=True)
class MoveController:
    """Gains, limits and tolerances of the controller that drives one move."""

    max_speed: float = 0.7
    """Top forward speed in m/s (the wheels allow 0.8)."""
    speed_gain: float = 7.0
    """Forward speed per metre of distance to the setpoint, 1/s: sets the braking."""
    turn_gain: float = 12.0
    """Yaw rate per radian of heading error, 1/s."""
    turn_in_place: float = 0.6
    """Heading error in radians above which the robot turns on the spot before driving."""
    arrive_radius: float = 0.03
    """The robot has arrived within this distance (m) of the setpoint..."""
    settle_speed: float = 0.05
    """...once its speed is below this (m/s)..."""
    settle_yaw_rate: float = 0.5
    """...and its yaw rate below this (rad/s)."""
    timeout: float = 3.0
    """Longest sim time (s) a move may take before it ends without arriving."""
    substeps: int = 10
    """Physics steps per controller update (10 x 2 ms: the controller runs at 50 Hz)."""


def wheel_commands(
    dx: float,
    dy: float,
    yaw: float,
    ctl: MoveController,
    half_track: float,
    rim_speed: float,
) -> tuple[float, float]:
    """Normalised ``(left, right)`` wheel commands towards a setpoint ``(dx, dy)`` away.

    ``half_track`` is half the distance between the wheels and ``rim_speed`` the forward speed
    at a full command, both in metres (per second). Far from the setpoint the robot steers onto
    the line to it, forwards or backwards, whichever needs less turning; within the arrival
    radius it only closes the distance along its heading, so it never spins on the spot there.
    """
    dist = math.hypot(dx, dy)
    cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
    along = dx * cos_yaw + dy * sin_yaw
    if dist < ctl.arrive_radius:
        v, w = ctl.speed_gain * along, 0.0
    else:
        heading_error = math.atan2(-dx * sin_yaw + dy * cos_yaw, along)
        direction = 1.0
        if abs(heading_error) > math.pi / 2:  # setpoint behind: back up instead
            direction = -1.0
            heading_error -= math.copysign(math.pi, heading_error)
        speed = min(ctl.max_speed, ctl.speed_gain * dist)
        speed *= max(0.0, 1.0 - abs(heading_error) / ctl.turn_in_place)
        v, w = direction * speed, ctl.turn_gain * heading_error
    left = (v - w * half_track) / rim_speed
    right = (v + w * half_track) / rim_speed
    peak = max(abs(left), abs(right), 1.0)
    return left / peak, right / peak


MoveListener = Callable[[TreasureMazeEnv], None]
"""Called after every controller update during a move, e.g. to capture video frames."""


class GridMoves(gym.Wrapper):
    """Turns the continuous env into the tutorial's four moves; see the module docstring.

    ``info`` of every step holds ``cell``, ``target`` (the setpoint cell), ``pose`` (x, y, yaw),
    ``sim_time`` and ``physics_steps`` of the move, ``arrived``, ``upright`` and the reward terms;
    a move the physics cut short adds ``fault`` (a name in :data:`~maze_mujoco.env.FAULTS`) and
    ``truncation_reason`` (its sentence).
    """

    def __init__(
        self, env: TreasureMazeEnv, controller: MoveController | None = None, obs: str = "xy"
    ):
        super().__init__(env)
        self.base: TreasureMazeEnv = env.unwrapped  # type: ignore[assignment]
        self.layout: Layout = self.base.layout
        self.controller = controller or MoveController()
        self.action_space = spaces.Discrete(4)
        self.observe = CellObservation(self.layout, obs)
        """The observation of any cell (see :mod:`maze_mujoco.observations`)."""
        self.observation_space = self.observe.space
        self.listeners: list[MoveListener] = []
        model = self.base.model
        self._half_track = float(model.body("left_wheel").pos[1])
        self._rim_speed = self.base.max_wheel_speed * float(model.geom("left_wheel").size[0])
        self.control_dt = model.opt.timestep * self.controller.substeps
        """Sim seconds between controller updates (and between listener calls)."""
        self._max_updates = math.ceil(self.controller.timeout / self.control_dt)
        self.cell = self.layout.start

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        _, info = self.env.reset(seed=seed, options=options)
        self.cell = info["cell"]
        return self.observe(self.cell), {"cell": self.cell, "pose": self.base.pose()}

    def step(self, action):
        action = check_action(action)
        layout, base, ctl = self.layout, self.base, self.controller
        target = layout.move(self.cell, action)
        gx, gy = layout.cell_to_world(target)
        qpos, qvel = base.data.qpos, base.data.qvel
        qa, va = base.qpos_adr, base.qvel_adr
        r2, s2 = ctl.arrive_radius**2, ctl.settle_speed**2
        t0 = base.data.time
        counts = base.warning_counts()
        arrived, updates, cell, last = False, 0, self.cell, t0
        for updates in range(self._max_updates + 1):  # noqa: B007 (used after the loop)
            x, y, _, qw, qx, qy, qz = qpos[qa : qa + 7].tolist()
            vx, vy, _, _, _, wz = qvel[va : va + 6].tolist()
            now = base.data.time
            if now < last or not math.isfinite(x + y):  # MuJoCo reset the sim, or lost it
                break
            last = now
            dx, dy = gx - x, gy - y
            cell = layout.world_to_cell(x, y)
            if layout.is_terminal(cell):  # the centre entered the treasure or a trap
                break
            if dx * dx + dy * dy < r2 and vx * vx + vy * vy < s2 and abs(wz) < ctl.settle_yaw_rate:
                arrived = True
                break
            if updates == self._max_updates:
                break
            yaw = yaw_from_quat(qw, qx, qy, qz)
            base.drive(
                wheel_commands(dx, dy, yaw, ctl, self._half_track, self._rim_speed), ctl.substeps
            )
            for listener in self.listeners:
                listener(base)
        base.data.ctrl[:] = 0.0
        fault = base.sim_fault(counts)
        if fault is not None:
            cell = self.cell  # the state is no longer the robot's: keep the last good cell
        elif not base.upright():
            fault = "tipped_over"
        elif not arrived and not layout.is_terminal(cell):
            fault = "stuck"
        self.cell = cell
        terms = reward_terms(layout, cell)
        terminated = layout.is_terminal(cell)
        info = {
            "cell": cell,
            "target": target,
            "action_name": ACTION_NAMES[action],
            "pose": base.pose(),
            "sim_time": updates * self.control_dt,
            "physics_steps": updates * ctl.substeps,
            "arrived": arrived,
            "upright": base.upright(),
            **terms,
        }
        if fault is not None:
            info["fault"] = fault
            info["truncation_reason"] = (
                f"{FAULTS[fault]} (within {ctl.timeout} s of sim time)"
                if fault == "stuck"
                else FAULTS[fault]
            )
        truncated = fault is not None and not terminated
        return self.observe(cell), sum(terms.values()), terminated, truncated, info

    def render(self):
        return self.env.render()


def make_grid_env(
    layout: str | Layout = "seed",
    render_mode: str | None = None,
    controller: MoveController | None = None,
    obs: str = "xy",
    **env_kwargs,
) -> GridMoves:
    """The ``TreasureMazeGrid-v0`` entry point: the continuous env behind :class:`GridMoves`."""
    base = TreasureMazeEnv(layout=layout, render_mode=render_mode, **env_kwargs)
    return GridMoves(base, controller, obs)


__all__ = ["GridMoves", "MoveController", "make_grid_env", "wheel_commands"]
