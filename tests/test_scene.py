"""The MJCF scene: the robot file, the maze built with MjSpec, cameras and the export."""

import subprocess
import sys

import mujoco
import numpy as np
import pytest

from maze_mujoco.layout import CELL_SIZE, WALL, load_layout, parse_layout
from maze_mujoco.scene import (
    ROBOT_XML,
    build_model,
    export_scene,
    top_camera_height,
    wall_boxes,
)


def test_robot_model_loads_on_its_own():
    model = mujoco.MjModel.from_xml_string(ROBOT_XML.read_text())
    assert model.nu == 2
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert model.opt.impratio >= 10
    assert all(model.actuator_forcelimited) and np.all(model.actuator_forcerange[:, 1] > 0)
    casters = [model.geom(n) for n in ("front_caster", "rear_caster")]
    assert all(g.condim[0] == 1 for g in casters)  # frictionless


def test_wall_boxes_cover_exactly_the_wall_cells(layout_name):
    layout = load_layout(layout_name)
    covered = set()
    for r0, c0, r1, c1 in wall_boxes(layout):
        cells = {(r, c) for r in range(r0, r1 + 1) for c in range(c0, c1 + 1)}
        assert not cells & covered
        covered |= cells
    assert covered == set(layout.walls)


def test_wall_runs_are_merged():
    layout = parse_layout("S####\n.####\n....T")
    assert wall_boxes(layout) == [(0, 1, 1, 4)]
    walls = load_layout("walls")
    assert len(wall_boxes(walls)) < len(walls.walls)


def test_scene_geometry_matches_the_layout(layout_name):
    layout = load_layout(layout_name)
    model = build_model(layout)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for cell in layout.free_cells:
        tile = model.geom(f"tile_{cell[0]}_{cell[1]}")
        np.testing.assert_allclose(tile.pos[:2], layout.cell_to_world(cell))
        assert tile.contype[0] == 0 and tile.conaffinity[0] == 0  # pictures, not obstacles
    for r, c in layout.traps:
        assert f"trap_{r}_{c}" in {model.geom(i).name for i in range(model.ngeom)}
    np.testing.assert_allclose(
        model.geom("treasure").pos[:2], layout.cell_to_world(layout.treasure)
    )
    # every wall cell's centre lies inside a colliding box
    for cell in layout.walls:
        x, y = layout.cell_to_world(cell)
        inside = [
            g
            for g in range(model.ngeom)
            if model.geom(g).name.startswith("wall_")
            and abs(x - model.geom_pos[g][0]) < model.geom_size[g][0]
            and abs(y - model.geom_pos[g][1]) < model.geom_size[g][1]
        ]
        assert inside, f"wall cell {cell} not covered"
    assert layout.char(layout.start) != WALL


def test_top_camera_sees_the_whole_maze():
    for layout in [load_layout("seed"), load_layout("corridor")]:
        height = top_camera_height(layout)
        half_fov = np.radians(45 / 2)
        seen_h, seen_w = height * np.tan(half_fov), height * np.tan(half_fov) * 4 / 3
        assert seen_w >= layout.extent[0] / 2 and seen_h >= layout.extent[1] / 2
        # the tighter side is filled, with no more than the walls and a small margin to spare
        assert min(seen_w / (layout.extent[0] / 2), seen_h / (layout.extent[1] / 2)) < 1.3


def test_export_scene_is_standalone(tmp_path):
    layout = load_layout("walls")
    path = export_scene(layout, tmp_path / "maze.xml")
    exported = mujoco.MjModel.from_xml_path(str(path))
    built = build_model(layout)
    assert (exported.ngeom, exported.nbody, exported.ncam, exported.nu) == (
        built.ngeom,
        built.nbody,
        built.ncam,
        built.nu,
    )
    assert exported.cam("top").id >= 0 and exported.cam("follow").id >= 0


def test_export_scene_command(tmp_path):
    out = tmp_path / "scene.xml"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "maze_mujoco.cli",
            "export-scene",
            "--layout",
            "corridor",
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert mujoco.MjModel.from_xml_path(str(out)).ngeom > 10
    bad = subprocess.run(
        [sys.executable, "-m", "maze_mujoco.cli", "export-scene", "--layout", "S.\n.Q"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "unknown character 'Q'" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_tiles_use_the_cell_size():
    model = build_model(load_layout("seed"))
    assert 2 * model.geom("tile_0_0").size[0] == pytest.approx(CELL_SIZE, abs=0.03)
