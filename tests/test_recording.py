"""Rerun recordings read back from the file: maze, robot, decisions, training curves."""

from __future__ import annotations

import math
import shutil
import subprocess
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

import maze_mujoco  # noqa: F401  (registers the envs)
from maze_mujoco import recording
from maze_mujoco.cli.record import main as record_main
from maze_mujoco.env import yaw_from_quat
from maze_mujoco.grid import make_grid_env
from maze_mujoco.layout import ACTION_DELTAS, CELL_SIZE, Layout, load_layout
from maze_mujoco.recording import (
    CAMERA,
    MOVE_METRICS,
    ROBOT,
    TRAIN_METRICS,
    flat_values,
    moves_per_second,
    record_episodes,
    record_training,
    value_colors,
    xyzw,
)
from maze_mujoco.runs import read_episode_log
from maze_mujoco.scene import wall_boxes

SEED, EPISODES, EPSILON, MAX_MOVES = 3, 2, 0.4, 12


def toy_q(layout: Layout):
    """A deterministic Q-function that prefers shorter BFS distances, batched like the trainer's."""
    dist = layout.distances_to_treasure()

    def one(obs: np.ndarray) -> list[float]:
        cell = layout.denormalise(obs)
        return [-float(dist.get(layout.move(cell, a), 20)) + 0.1 * a for a in range(4)]

    def q(obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        return np.array(one(obs) if obs.ndim == 1 else [one(o) for o in obs])

    return q


def replay(layout: Layout, q_function, seed: int, episodes: int, epsilon: float, max_moves: int):
    """The same rollout as record_episodes, unrecorded: what the env returned, move by move."""
    env = make_grid_env(layout)
    updates = []
    env.listeners.append(lambda base: updates.append(base.data.time))
    rng = np.random.default_rng(seed)
    moves = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed if k == 0 else None)
        for _ in range(max_moves):
            q = q_function(obs)
            explored = rng.random() < epsilon
            action = int(rng.integers(4)) if explored else int(np.argmax(q))
            before = env.cell
            obs, reward, terminated, truncated, info = env.step(action)
            moves.append(
                {"episode": k, "action": action, "q": q, "from": before, "reward": reward, **info}
            )
            if terminated or truncated:
                break
    return moves, len(updates)


def rows(path: Path) -> dict[str, list[dict]]:
    """Every chunk of the recording as rows per entity, static rows under ``entity + ':static'``."""
    out: dict[str, list[dict]] = defaultdict(list)
    for chunk in RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n != "rerun.controls.RowId"]
        cols = {}
        for n in names:
            column = batch.column(n)
            if pa.types.is_duration(column.type) or pa.types.is_timestamp(column.type):
                column = column.cast(pa.int64())  # nanoseconds: datetime cannot hold them
            cols[n] = column.to_pylist()
        key = chunk.entity_path.lstrip("/") + (":static" if chunk.is_static else "")
        for i in range(chunk.num_rows):
            out[key].append({n: cols[n][i] for n in names})
    for value in out.values():
        if "sim_time" in (value[0] if value else {}):
            value.sort(key=lambda r: r["sim_time"])
        elif "episode" in (value[0] if value else {}):
            value.sort(key=lambda r: r["episode"])
    return out


def seconds(row: dict) -> float:
    return row["sim_time"] / 1e9


@pytest.fixture(scope="module")
def rollout(tmp_path_factory):
    layout = load_layout("walls")
    q = toy_q(layout)
    path = tmp_path_factory.mktemp("rec") / "rollout.rrd"
    stats = record_episodes(
        layout,
        q,
        path,
        episodes=EPISODES,
        seed=SEED,
        epsilon=EPSILON,
        max_moves=MAX_MOVES,
        properties={"config": {"lr": 0.001, "note": None, "nested": {"a": 1}}},
    )
    moves, updates = replay(layout, q, SEED, EPISODES, EPSILON, MAX_MOVES)
    return {
        "layout": layout,
        "path": path,
        "stats": stats,
        "rows": rows(path),
        "moves": moves,
        "updates": updates,
        "q": q,
    }


# --- pure pieces -----------------------------------------------------------------------------


def test_quaternion_order_is_converted_from_wxyz_to_xyzw():
    np.testing.assert_array_equal(xyzw([1.0, 2.0, 3.0, 4.0]), [2.0, 3.0, 4.0, 1.0])
    np.testing.assert_array_equal(xyzw([[1, 0, 0, 0], [0, 0, 0, 1]]), [[0, 0, 0, 1], [0, 0, 1, 0]])


def test_value_colours_run_from_low_to_high_and_handle_a_constant():
    colors = value_colors(np.array([-10.0, 0.0, 10.0]))
    assert colors.shape == (3, 4) and colors.dtype == np.uint8
    np.testing.assert_array_equal(colors[0, :3], recording.VALUE_RAMP[0])
    np.testing.assert_array_equal(colors[-1, :3], recording.VALUE_RAMP[-1])
    assert len({tuple(c) for c in value_colors(np.array([2.0, 2.0]))}) == 1


def test_moves_per_second_uses_the_difference_between_rows():
    first = {"moves": 100, "wall_seconds": 2.0}
    second = {"moves": 400, "wall_seconds": 5.0}
    assert moves_per_second(first, None) == 50.0
    assert moves_per_second(second, first) == 100.0
    assert math.isnan(moves_per_second(first, first))


def test_flat_values_flattens_nested_config_and_drops_none():
    assert flat_values({"a": 1, "b": None, "c": {"d": "x"}, "e": [1, 2]}) == {
        "a": 1,
        "c.d": "x",
        "e": "[1, 2]",
    }


# --- a recorded rollout ----------------------------------------------------------------------


def test_the_file_verifies_and_holds_one_recording(rollout):
    reader = RrdReader(rollout["path"])
    assert len(reader.recordings()) == 1
    assert not rollout["path"].with_name(rollout["path"].name + ".partial").exists()
    rerun = shutil.which("rerun")
    if rerun is None:
        pytest.skip("the rerun CLI is not on PATH")
    result = subprocess.run([rerun, "rrd", "verify", str(rollout["path"])], capture_output=True)
    assert result.returncode == 0, result.stderr.decode()


def test_the_maze_is_static_and_matches_the_scene(rollout):
    r, layout = rollout["rows"], rollout["layout"]
    maze = [k for k in r if k.startswith("world/maze")]
    assert maze and all(k.endswith(":static") for k in maze)
    walls = r["world/maze/walls:static"][0]
    assert len(walls["Boxes3D:centers"]) == 4 + len(wall_boxes(layout))  # the boundary and #-runs
    r0, c0, r1, c1 = wall_boxes(layout)[0]
    (x0, y0), (x1, y1) = layout.cell_to_world((r0, c0)), layout.cell_to_world((r1, c1))
    centre = ((x0 + x1) / 2, (y0 + y1) / 2)
    assert any(np.allclose(c[:2], centre) for c in walls["Boxes3D:centers"])
    floor = r["world/maze/floor:static"][0]
    open_cells = [
        (i, j)
        for i in range(layout.n_rows)
        for j in range(layout.n_cols)
        if layout.char((i, j)) != "#"
    ]
    assert len(floor["Boxes3D:centers"]) == len(open_cells)
    assert len(r["world/maze/traps:static"][0]["Cylinders3D:centers"]) == len(layout.traps)
    ((tx, ty, _),) = r["world/maze/treasure:static"][0]["Cylinders3D:centers"]
    assert np.allclose((tx, ty), layout.cell_to_world(layout.treasure))
    assert len(r["world/maze/labels:static"][0]["Points3D:labels"]) == len(open_cells)
    assert r["world:static"][0]["ViewCoordinates:xyz"]


def test_the_robot_shape_is_static_under_the_moving_pose(rollout):
    r = rollout["rows"]
    chassis = r["world/robot/chassis:static"][0]
    assert chassis["Cylinders3D:radii"] == [pytest.approx(0.1)]
    wheel = r["world/robot/left_wheel:static"][0]
    assert wheel["Cylinders3D:centers"][0][1] == pytest.approx(0.115)
    assert wheel["Cylinders3D:radii"] == [pytest.approx(0.04)]


def test_world_robot_has_one_row_per_frame_at_a_steady_rate(rollout):
    robot = rollout["rows"][ROBOT]
    # One frame per controller update, plus each episode's start pose.
    assert len(robot) == rollout["updates"] + EPISODES == rollout["stats"].frames
    times = np.array([seconds(x) for x in robot])
    assert np.all(np.diff(times) > 0)  # one steady timeline across episodes
    steps = np.diff(times)
    dt = 0.02  # the controller period: 10 physics steps of 2 ms
    assert np.median(steps) == pytest.approx(dt)
    assert 1 / np.median(steps) >= 30
    assert len(rollout["rows"]["metrics/wheels/command"]) == len(robot)
    assert len(rollout["rows"]["metrics/wheels/measured"]) == len(robot)


def test_robot_pose_at_the_end_of_each_move_matches_the_env(rollout):
    robot, moves = rollout["rows"][ROBOT], rollout["moves"]
    last_per_move: dict[tuple[int, int], dict] = {}
    for row in robot:
        last_per_move[(row["episode"], row["move"])] = row
    checked = 0
    for index, move in enumerate(moves):
        row = last_per_move.get((move["episode"], index))
        if row is None:  # a move that ended before the controller ran: no new frame
            continue
        ((x, y, _),) = row["Transform3D:translation"]
        ((qx, qy, qz, qw),) = row["Transform3D:quaternion"]
        px, py, pyaw = move["pose"]
        assert (x, y) == pytest.approx((px, py), abs=1e-5)
        assert math.remainder(yaw_from_quat(qw, qx, qy, qz) - pyaw, math.tau) == pytest.approx(
            0.0, abs=1e-5
        )
        checked += 1
    assert checked > len(moves) // 2


def test_per_move_entities_have_one_row_per_move_and_match_the_env(rollout):
    r, moves, layout = rollout["rows"], rollout["moves"], rollout["layout"]
    n = len(moves)
    assert sum(rollout["stats"].moves) == n
    for name in ("action", "epsilon", "q", "cell", "reward", "return"):
        assert len(r[f"{MOVE_METRICS}/{name}"]) == n, name
    for key in ("world/setpoint", "world/q_values", "log/moves", "policy/robot"):
        assert len(r[key]) == n, key
    by_move = lambda name: sorted(r[f"{MOVE_METRICS}/{name}"], key=lambda x: x["move"])  # noqa: E731
    actions = [x["Scalars:scalars"][0] for x in by_move("action")]
    assert actions == [m["action"] for m in moves]
    rewards = [x["Scalars:scalars"][0] for x in by_move("reward")]
    assert rewards == pytest.approx([m["reward"] for m in moves])
    cells = [tuple(x["Scalars:scalars"]) for x in by_move("cell")]
    assert cells == [tuple(map(float, m["cell"])) for m in moves]
    qs = [x["Scalars:scalars"] for x in by_move("q")]
    assert np.allclose(qs, [m["q"] for m in moves])
    assert [x["Scalars:scalars"][0] for x in by_move("epsilon")] == [EPSILON] * n
    returns = [x["Scalars:scalars"][0] for x in by_move("return")]
    expected, total, episode = [], 0.0, 0
    for m in moves:
        total = (0.0 if m["episode"] != episode else total) + m["reward"]
        episode = m["episode"]
        expected.append(total)
    assert returns == pytest.approx(expected)
    assert rollout["stats"].returns == pytest.approx(
        [sum(m["reward"] for m in moves if m["episode"] == k) for k in range(EPISODES)]
    )
    setpoints = sorted(r["world/setpoint"], key=lambda x: x["move"])
    for row, m in zip(setpoints, moves, strict=True):
        ((x, y, _),) = row["Points3D:positions"]
        assert (x, y) == pytest.approx(layout.cell_to_world(m["target"]))


def test_decisions_are_logged_at_the_move_start_and_outcomes_at_its_end(rollout):
    r = rollout["rows"]
    action = {x["move"]: seconds(x) for x in r[f"{MOVE_METRICS}/action"]}
    reward = {x["move"]: seconds(x) for x in r[f"{MOVE_METRICS}/reward"]}
    assert all(action[k] <= reward[k] for k in action)
    assert sum(reward[k] - action[k] >= 0.2 for k in action) > 0  # real moves take sim time


def test_policy_map_and_properties(rollout):
    r, layout = rollout["rows"], rollout["layout"]
    arrows = r["policy/arrows:static"][0]
    assert len(arrows["Arrows2D:origins"]) == len(layout.free_cells)
    labels = r["policy/labels:static"][0]["Points2D:labels"]
    assert len(labels) == layout.n_rows * layout.n_cols
    best = int(np.argmax(rollout["q"](layout.normalise(layout.start))))
    vectors = dict(
        zip(map(tuple, arrows["Arrows2D:origins"]), arrows["Arrows2D:vectors"], strict=True)
    )
    dx, dy = vectors[recording.map_point(layout.start)]
    dr, dc = ACTION_DELTAS[best]
    assert (np.sign(dx), np.sign(dy)) == (np.sign(dc), np.sign(dr))
    versions = r["__properties/versions:static"][0]
    assert versions["rerun-sdk"] == [rr.__version__]
    rollout_props = r["__properties/rollout:static"][0]
    assert rollout_props["seed"] == [SEED] and rollout_props["episodes"] == [EPISODES]
    config = r["__properties/config:static"][0]
    assert config["lr"] == [0.001] and config["nested.a"] == [1] and "note" not in config


def test_a_random_policy_logs_no_q_values(tmp_path):
    path = tmp_path / "random.rrd"
    stats = record_episodes("tiny", None, path, seed=1, max_moves=4)
    r = rows(path)
    assert f"{MOVE_METRICS}/q" not in r and "world/q_values" not in r
    assert len(r[f"{MOVE_METRICS}/action"]) == sum(stats.moves) >= 1
    assert "policy/cells:static" in r and "policy/arrows:static" not in r


def test_two_recordings_in_one_process_do_not_mix(tmp_path):
    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    record_episodes("tiny", None, a, seed=1, max_moves=2)
    record_episodes("seed", None, b, seed=2, max_moves=2)
    ids = {RrdReader(p).recordings()[0].recording_id for p in (a, b)}
    assert len(ids) == 2
    grids = [rows(p)["__properties/rollout:static"][0]["layout"] for p in (a, b)]
    assert grids == [["tiny"], ["seed"]]


def test_a_failed_rollout_leaves_no_file(tmp_path):
    path = tmp_path / "broken.rrd"

    def broken(obs):
        if np.asarray(obs).ndim == 2:
            return np.zeros((len(obs), 4))
        raise RuntimeError("network exploded")

    with pytest.raises(RuntimeError, match="exploded"):
        record_episodes("tiny", broken, path)
    assert list(tmp_path.iterdir()) == []


def test_bad_arguments_raise_value_errors(tmp_path):
    with pytest.raises(ValueError, match="episodes"):
        record_episodes("tiny", None, tmp_path / "x.rrd", episodes=0)
    with pytest.raises(ValueError, match="epsilon"):
        record_episodes("tiny", None, tmp_path / "x.rrd", epsilon=2.0)
    with pytest.raises(ValueError, match="not a folder"):
        record_episodes("tiny", None, tmp_path / "missing" / "x.rrd")


def test_camera_frames_are_jpeg_on_sim_time(tmp_path):
    env = make_grid_env("tiny", width=32, height=24)
    try:
        env.reset(seed=0)
        env.unwrapped.render_camera("top")
    except Exception as err:  # no GL context on this machine
        pytest.skip(f"cannot render: {err}")
    finally:
        env.close()
    path = tmp_path / "camera.rrd"
    stats = record_episodes(
        "tiny", None, path, seed=0, max_moves=2, camera_frames=True, camera_fps=5.0
    )
    frames = rows(path)[CAMERA]
    assert len(frames) == stats.camera_frames >= 1
    assert all(f["EncodedImage:media_type"] == ["image/jpeg"] for f in frames)
    times = [seconds(f) for f in frames]
    assert np.diff(times) == pytest.approx(np.full(len(times) - 1, 0.2), abs=0.021)


# --- training --------------------------------------------------------------------------------


def test_training_curves_have_one_row_per_episode(tmp_path):
    csv_path = tmp_path / "episodes.csv"
    csv_path.write_text(
        "episode,moves,length,return,outcome,epsilon,loss,status,wall_seconds\n"
        "1,10,10,-11.0,trap,1.0,nan,still learning,0.5\n"
        "2,30,20,-12.0,trap,0.9,0.25,still learning,1.5\n"
        "3,38,8,9.3,treasure,0.8,0.125,solved,1.9\n",
        encoding="utf-8",
    )
    log = read_episode_log(csv_path)
    assert log[0]["episode"] == 1 and math.isnan(log[0]["loss"]) and log[2]["outcome"] == "treasure"
    layout = load_layout("seed")
    path = record_training(
        tmp_path / "training.rrd",
        log,
        layout=layout,
        q_function=toy_q(layout),
        properties={"config": {"seed": 0}},
    )
    r = rows(path)
    returns = [x["Scalars:scalars"][0] for x in r[f"{TRAIN_METRICS}/return"]]
    assert returns == [-11.0, -12.0, 9.3]
    assert [x["episode"] for x in r[f"{TRAIN_METRICS}/return"]] == [1, 2, 3]
    assert [x["Scalars:scalars"][0] for x in r[f"{TRAIN_METRICS}/loss"]] == [0.25, 0.125]
    rate = [x["Scalars:scalars"][0] for x in r[f"{TRAIN_METRICS}/moves_per_second"]]
    assert rate == pytest.approx([20.0, 20.0, 20.0])
    assert len(r[f"{TRAIN_METRICS}/epsilon"]) == 3 and len(r["log/episodes"]) == 3
    assert [x["episode"] for x in r["policy/arrows"]] == [3]


def test_training_recorder_discards_the_file_on_error(tmp_path):
    path = tmp_path / "training.rrd"
    with pytest.raises(KeyError), recording.TrainingRecorder(path) as recorder:
        recorder.log_episode({"episode": 1, "moves": 5, "return": 1.0, "wall_seconds": 1.0})
        recorder.log_episode({"return": 2.0})
    assert list(tmp_path.iterdir()) == []


# --- the command -----------------------------------------------------------------------------


def test_record_command_writes_a_file_without_a_checkpoint(tmp_path, capsys):
    out = tmp_path / "rollout.rrd"
    code = record_main(
        ["-o", str(out), "--layout", "tiny", "--episodes", "2", "--max-moves", "3"],
        prog="maze-mujoco record",
    )
    assert code == 0 and out.is_file()
    assert "rerun" in capsys.readouterr().out
    assert len({x["episode"] for x in rows(out)[ROBOT]}) == 2


def test_record_command_reports_bad_input(tmp_path, capsys):
    assert record_main(["-o", str(tmp_path / "no" / "x.rrd")], prog="rec") == 2
    assert "not a folder" in capsys.readouterr().err
    assert (
        record_main([str(tmp_path / "missing.pt"), "-o", str(tmp_path / "x.rrd")], prog="rec") == 2
    )
    assert "no checkpoint" in capsys.readouterr().err


def test_cell_size_matches_the_recorded_tiles(rollout):
    floor = rollout["rows"]["world/maze/floor:static"][0]
    half = floor["Boxes3D:half_sizes"][0]
    assert CELL_SIZE / 2 - 0.02 < half[0] < CELL_SIZE / 2


def test_outcomes_use_the_rollout_labels(tmp_path):
    stats = record_episodes("tiny", None, tmp_path / "t.rrd", seed=1, max_moves=1)
    assert stats.outcomes == ["timeout"]  # one move cannot reach the treasure: not "tipped over"
