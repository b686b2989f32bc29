"""The MJCF scene: the robot from ``models/robot.xml`` plus a layout's maze, built with MjSpec.

Everything is built in memory: the floor tiles, the boundary and ``#`` walls (runs merged into
few boxes), the traps and the treasure as coloured markers, a top-down camera fitted to the maze
and the robot's own ``follow`` camera. Markers are visual only (they never collide), so the
robot drives onto trap and treasure cells exactly as onto free ones.
"""

from __future__ import annotations

import math
from importlib.resources import files
from pathlib import Path

import mujoco

from maze_mujoco.atomic import atomic_write_text
from maze_mujoco.layout import (
    CELL_SIZE,
    COLORS,
    START,
    TRAP,
    TREASURE,
    WALL,
    Cell,
    Layout,
)

ROBOT_XML = files("maze_mujoco.models").joinpath("robot.xml")
ROBOT_BODY = "robot"
WHEEL_ACTUATORS = ("left_wheel", "right_wheel")
CAMERAS = ("top", "follow")

WALL_HEIGHT = 0.2
WALL_THICKNESS = 0.05
TILE_HEIGHT = 0.001
TILE_GAP = 0.01
"""Tiles are inset by this much (m) on every side, so the grid shows on the floor."""

TOP_CAMERA_FOVY = 45.0
TOP_CAMERA_ASPECT = 4 / 3
TOP_CAMERA_MARGIN = 1.08
"""The top camera is placed so the maze plus its walls fill a 4:3 picture with a small margin."""

Box = tuple[int, int, int, int]
"""A block of wall cells: first row, first column, last row, last column (inclusive)."""


def wall_boxes(layout: Layout) -> list[Box]:
    """Cover the ``#`` cells with few rectangles: row runs, merged down while they line up."""
    runs: list[Box] = []
    for r, row in enumerate(layout.grid):
        c = 0
        while c < layout.n_cols:
            if row[c] != WALL:
                c += 1
                continue
            end = c
            while end + 1 < layout.n_cols and row[end + 1] == WALL:
                end += 1
            runs.append((r, c, r, end))
            c = end + 1
    merged: list[Box] = []
    for r0, c0, r1, c1 in runs:
        for i, (m0, mc0, m1, mc1) in enumerate(merged):
            if (mc0, mc1) == (c0, c1) and m1 == r0 - 1:
                merged[i] = (m0, mc0, r1, mc1)
                break
        else:
            merged.append((r0, c0, r1, c1))
    return merged


def top_camera_height(layout: Layout) -> float:
    """Height at which the ``top`` camera sees the whole maze in a 4:3 picture."""
    width, height = layout.extent
    half_w = width / 2 + WALL_THICKNESS
    half_h = height / 2 + WALL_THICKNESS
    half_fov = math.radians(TOP_CAMERA_FOVY) / 2
    return TOP_CAMERA_MARGIN * max(half_h, half_w / TOP_CAMERA_ASPECT) / math.tan(half_fov)


def _box_centre(layout: Layout, box: Box) -> tuple[float, float, float, float]:
    """World centre ``(x, y)`` and half sizes of a block of cells."""
    r0, c0, r1, c1 = box
    x0, y0 = layout.cell_to_world((r0, c0))
    x1, y1 = layout.cell_to_world((r1, c1))
    return (
        (x0 + x1) / 2,
        (y0 + y1) / 2,
        (c1 - c0 + 1) * CELL_SIZE / 2,
        (r1 - r0 + 1) * CELL_SIZE / 2,
    )


def build_spec(layout: Layout) -> mujoco.MjSpec:
    """The robot's MJCF with ``layout``'s maze added around it, as an uncompiled MjSpec."""
    spec = mujoco.MjSpec.from_string(ROBOT_XML.read_text())
    spec.modelname = f"treasure_maze_{layout.name}"
    world = spec.worldbody
    width, height = layout.extent

    spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.55, 0.65, 0.8],
        rgb2=[0.1, 0.1, 0.15],
        width=256,
        height=256,
    )
    # Matte surfaces: the top camera looks straight down the headlight, so shiny tiles glare.
    spec.add_material(name="matte", specular=0.0, shininess=0.0, reflectance=0.0)
    world.add_light(
        name="sun",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[0, 0, 4],
        dir=[0.3, 0.3, -1],
        diffuse=[0.4, 0.4, 0.4],
        castshadow=False,
    )
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]

    # Collision floor: one plane under the whole maze. The tiles above it are only pictures.
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[width / 2 + 1, height / 2 + 1, 0.05],
        rgba=[0.2, 0.2, 0.22, 1],
    )
    for r, row in enumerate(layout.grid):
        for c, ch in enumerate(row):
            if ch == WALL:
                continue
            _add_tile(world, layout, (r, c), ch)

    t = WALL_THICKNESS
    half_w, half_h = width / 2, height / 2
    boundary = {
        "north": ([0, half_h + t / 2], [half_w + t, t / 2]),
        "south": ([0, -half_h - t / 2], [half_w + t, t / 2]),
        "east": ([half_w + t / 2, 0], [t / 2, half_h]),
        "west": ([-half_w - t / 2, 0], [t / 2, half_h]),
    }
    for side, (xy, half) in boundary.items():
        _add_wall(world, f"wall_{side}", xy, half)
    for i, box in enumerate(wall_boxes(layout)):
        x, y, hx, hy = _box_centre(layout, box)
        _add_wall(world, f"wall_{i}", [x, y], [hx, hy])

    world.add_camera(
        name="top", pos=[0, 0, top_camera_height(layout)], quat=[1, 0, 0, 0], fovy=TOP_CAMERA_FOVY
    )
    return spec


def _add_wall(world: mujoco.MjsBody, name: str, xy: list[float], half: list[float]) -> None:
    world.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[xy[0], xy[1], WALL_HEIGHT / 2],
        size=[half[0], half[1], WALL_HEIGHT / 2],
        rgba=list(COLORS[WALL]),
        material="matte",
    )


def _add_tile(world: mujoco.MjsBody, layout: Layout, cell: Cell, ch: str) -> None:
    """A coloured floor tile; traps get a dark pit disc, the treasure a gold coin on top."""
    x, y = layout.cell_to_world(cell)
    half = CELL_SIZE / 2 - TILE_GAP
    visual = {"contype": 0, "conaffinity": 0, "group": 1}
    world.add_geom(
        name=f"tile_{cell[0]}_{cell[1]}",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[x, y, TILE_HEIGHT / 2],
        size=[half, half, TILE_HEIGHT / 2],
        rgba=list(COLORS[ch]),
        material="matte",
        **visual,
    )
    if ch == TRAP:
        world.add_geom(
            name=f"trap_{cell[0]}_{cell[1]}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[x, y, TILE_HEIGHT * 1.5],
            size=[0.3 * CELL_SIZE, TILE_HEIGHT / 2, 0],
            rgba=[0.05, 0.02, 0.02, 1],
            **visual,
        )
    elif ch == TREASURE:
        world.add_geom(
            name="treasure",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[x, y, 0.01],
            size=[0.2 * CELL_SIZE, 0.008, 0],
            rgba=[1.0, 0.85, 0.2, 1],
            **visual,
        )
    elif ch == START:
        world.add_site(
            name="start",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            pos=[x, y, TILE_HEIGHT],
            size=[0.02, 0, 0],
            rgba=list(COLORS[START]),
        )


def build_model(layout: Layout) -> mujoco.MjModel:
    """Compile ``layout``'s scene."""
    return build_spec(layout).compile()


def export_scene(layout: Layout, path: str | Path) -> Path:
    """Write the compiled scene as one standalone MJCF file (no includes, no other files)."""
    return atomic_write_text(path, build_spec(layout).to_xml())
