"""Physics faults end a move cleanly; property-based tests of the parser and the wrapper."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maze_mujoco.env import TreasureMazeEnv
from maze_mujoco.grid import MoveController, make_grid_env
from maze_mujoco.ideal import IdealMazeEnv
from maze_mujoco.layout import CELL_SIZE, CHARS, Layout, parse_layout


def _assert_clean_after_reset(env) -> None:
    obs, info = env.reset(seed=3)
    assert info["cell"] == env.layout.start
    _, reward, terminated, truncated, info = env.step(1)
    assert (reward, terminated, truncated) == (pytest.approx(-0.1), False, False)
    assert info["arrived"] and "truncation_reason" not in info


def test_divergence_mid_move_truncates_and_keeps_the_last_good_cell():
    env = make_grid_env("seed")
    env.reset(seed=0)

    def blow_up(base):
        if base.data.time > 0.2:
            base.data.qvel[:] = 1e12

    env.listeners.append(blow_up)
    obs, reward, terminated, truncated, info = env.step(1)
    assert truncated and not terminated
    assert "physics" in info["truncation_reason"]
    assert info["cell"] == (0, 0) and env.layout.denormalise(obs) == (0, 0)
    assert np.all(np.isfinite(obs))
    env.listeners.clear()
    _assert_clean_after_reset(env)


def test_robot_pushed_over_is_detected():
    env = make_grid_env("seed")
    env.reset(seed=0, options={"start_cell": (4, 0)})

    def push(base):  # a 0.15 s roll torque: enough to lay the robot on its side
        base.data.xfrc_applied[base.body, 3] = 3.0 if 0.1 < base.data.time < 0.25 else 0.0

    env.listeners.append(push)
    _, _, terminated, truncated, info = env.step(1)
    assert truncated or terminated
    assert info["truncation_reason"] == "the robot tipped over" and not info["upright"]
    env.listeners.clear()
    env.base.data.xfrc_applied[:] = 0.0
    _assert_clean_after_reset(env)


def test_stuck_robot_times_out_and_truncates():
    env = make_grid_env("seed", controller=MoveController(max_speed=0.01, timeout=0.5))
    env.reset(seed=0)
    _, _, terminated, truncated, info = env.step(1)
    assert truncated and not terminated and not info["arrived"]
    assert "stuck" in info["truncation_reason"]
    assert info["sim_time"] == pytest.approx(0.5, abs=0.03)


def test_continuous_env_truncates_on_divergence():
    env = TreasureMazeEnv("seed")
    env.reset(seed=0)
    env.data.qvel[:] = 1e12
    obs, _, terminated, truncated, info = env.step([1.0, 1.0])
    assert truncated and not terminated and "truncation_reason" in info
    assert env.observation_space.contains(obs)
    env.reset(seed=1)
    _, _, terminated, truncated, _ = env.step([0.5, 0.5])
    assert not (terminated or truncated)


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.sampled_from(CHARS + " \n\tQ?"), max_size=120))
def test_any_text_parses_or_raises_value_error(text):
    try:
        layout = parse_layout(text)
    except ValueError as err:
        assert str(err)
        return
    assert isinstance(layout, Layout)
    assert layout.optimal_moves >= 1


@st.composite
def small_layouts(draw) -> Layout:
    rows, cols = draw(st.integers(2, 5)), draw(st.integers(2, 5))
    cells = draw(st.lists(st.sampled_from("...#X"), min_size=rows * cols, max_size=rows * cols))
    order = draw(st.permutations(range(rows * cols)))
    cells[order[0]], cells[order[1]] = "S", "T"
    text = "\n".join("".join(cells[r * cols : (r + 1) * cols]) for r in range(rows))
    try:
        return parse_layout(text)
    except ValueError:
        return parse_layout("S.\n.T")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layout=small_layouts(), actions=st.lists(st.integers(0, 3), min_size=1, max_size=12))
def test_any_action_sequence_keeps_the_robot_in_the_maze_and_on_the_ideal_cell(layout, actions):
    phys, ideal = make_grid_env(layout), IdealMazeEnv(layout)
    phys.reset(seed=0)
    ideal.reset(seed=0)
    half_w, half_h = layout.extent[0] / 2, layout.extent[1] / 2
    for action in actions:
        _, _, p_term, p_trunc, p_info = phys.step(action)
        _, _, i_term, _, i_info = ideal.step(action)
        assert p_info["cell"] == i_info["cell"] and p_term == i_term and not p_trunc
        x, y, _ = p_info["pose"]
        assert abs(x) < half_w and abs(y) < half_h
        if not p_term:
            cx, cy = layout.cell_to_world(p_info["cell"])
            assert np.hypot(x - cx, y - cy) < 0.1 * CELL_SIZE
        if p_term:
            break
