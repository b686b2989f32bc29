"""Environment contracts: Gymnasium and SB3 checkers, seeding, rewards, and physics fidelity."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from maze_mujoco.env import TreasureMazeEnv
from maze_mujoco.grid import MoveController, make_grid_env, wheel_commands
from maze_mujoco.ideal import IdealMazeEnv
from maze_mujoco.layout import CELL_SIZE, load_layout

ENV_IDS = [
    "maze_mujoco/TreasureMaze-v0",
    "maze_mujoco/TreasureMazeGrid-v0",
    "maze_mujoco/TreasureMazeIdeal-v0",
]


def _inner(env: gym.Env) -> gym.Env:
    """The env below Gymnasium's TimeLimit/OrderEnforcing/PassiveChecker wrappers."""
    while isinstance(env, gym.Wrapper) and type(env).__module__.startswith("gymnasium"):
        env = env.env
    return env


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id):
    env = _inner(gym.make(env_id, layout="walls", render_mode="rgb_array"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "env differs from unwrapped": by design
        check_env(env, skip_render_check=False)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_stable_baselines3_check_env(env_id):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = _inner(gym.make(env_id))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_checker.check_env(env, warn=True)
    assert not [w for w in caught if "stable_baselines3" in str(w.filename)], [
        str(w.message) for w in caught
    ]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_trajectory(env_id):
    def run(seed):
        env = gym.make(env_id, layout="seed")
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        out = [np.asarray(obs).copy()]
        for _ in range(15):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            out.append(np.concatenate([np.asarray(obs, dtype=float), [reward, terminated]]))
            if terminated or truncated:
                obs, _ = env.reset()
                out.append(np.asarray(obs).copy())
        return np.concatenate([np.ravel(o) for o in out])

    a, b = run(3), run(3)
    np.testing.assert_array_equal(a, b)
    if env_id.endswith("TreasureMaze-v0"):  # the reset noise follows the seed
        assert not np.array_equal(a, run(4))


def test_time_limit_is_100_moves_and_configurable():
    assert gym.make("maze_mujoco/TreasureMazeGrid-v0").spec.max_episode_steps == 100
    env = gym.make("maze_mujoco/TreasureMazeIdeal-v0", max_episode_steps=3)
    env.reset(seed=0)
    results = [env.step(0)[2:4] for _ in range(3)]  # "up" at (0, 0) never moves
    assert results == [(False, False), (False, False), (False, True)]


@pytest.mark.parametrize("make", [make_grid_env, IdealMazeEnv])
def test_treasure_and_trap_end_the_episode_with_the_right_reward(make):
    env = make("seed")
    env.reset(seed=0, options={"start_cell": (4, 3)})
    _, reward, terminated, truncated, info = env.step(1)  # right onto the treasure
    assert (reward, terminated, truncated, info["cell"]) == (10.0, True, False, (4, 4))
    assert info["reward_treasure"] == 10.0
    env.reset(seed=0, options={"start_cell": (0, 1)})
    _, reward, terminated, truncated, info = env.step(2)  # down into the trap at (1, 1)
    assert (reward, terminated, truncated, info["cell"]) == (-10.0, True, False, (1, 1))
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(1)
    assert (reward, terminated, info["cell"]) == (pytest.approx(-0.1), False, (0, 1))
    terms = [k for k in info if k.startswith("reward_")]
    assert sum(info[k] for k in terms) == pytest.approx(reward)


@pytest.mark.parametrize(
    ("layout", "start", "action"),
    [("seed", (0, 0), 0), ("seed", (0, 0), 3), ("seed", (4, 0), 2), ("walls", (1, 1), 1)],
)
def test_driving_into_a_wall_leaves_the_robot_in_its_cell(layout, start, action):
    env = make_grid_env(layout)
    env.reset(seed=1, options={"start_cell": start})
    for _ in range(3):
        _, reward, terminated, _, info = env.step(action)
        assert info["cell"] == start and info["target"] == start
        assert info["arrived"] and info["upright"] and not terminated
        assert reward == pytest.approx(-0.1)
    x, y, _ = info["pose"]
    assert np.hypot(*np.subtract((x, y), env.layout.cell_to_world(start))) < 0.1 * CELL_SIZE


@pytest.mark.parametrize("layout_name", ["seed", "walls"])
def test_physical_moves_equal_ideal_moves(layout_name):
    """2,000 random moves from random free starts: every physical cell equals the ideal one."""
    phys, ideal = make_grid_env(layout_name), IdealMazeEnv(layout_name)
    layout = phys.layout
    rng = np.random.default_rng(7)
    moves, episodes, worst = 0, 0, 0.0
    while moves < 2000:
        start = layout.free_cells[rng.integers(len(layout.free_cells))]
        seed = int(rng.integers(2**31))
        phys.reset(seed=seed, options={"start_cell": start})
        ideal.reset(seed=seed, options={"start_cell": start})
        episodes += 1
        for _ in range(30):
            action = int(rng.integers(4))
            p_obs, p_rew, p_term, p_trunc, p_info = phys.step(action)
            i_obs, i_rew, i_term, _, i_info = ideal.step(action)
            moves += 1
            assert p_info["cell"] == i_info["cell"], (start, action, p_info)
            np.testing.assert_array_equal(p_obs, i_obs)
            assert (p_rew, p_term, p_trunc) == (i_rew, i_term, False)
            assert p_info["upright"]
            if p_term:
                break
            assert p_info["arrived"], p_info
            x, y, _ = p_info["pose"]
            cx, cy = layout.cell_to_world(p_info["cell"])
            worst = max(worst, float(np.hypot(x - cx, y - cy)))
    assert worst < 0.1 * CELL_SIZE
    assert episodes > 50


def test_moves_report_sim_time_and_physics_steps():
    env = make_grid_env("seed")
    env.reset(seed=0)
    _, _, _, _, info = env.step(1)
    assert 0.2 < info["sim_time"] < env.controller.timeout
    assert info["physics_steps"] == pytest.approx(info["sim_time"] / 0.002, abs=1)
    assert info["physics_steps"] % env.controller.substeps == 0


def test_continuous_env_events_and_penalty():
    env = TreasureMazeEnv("tiny", reset_noise_scale=0.0)
    obs, info = env.reset(seed=0)
    assert info["cell"] == (0, 0)
    x0 = obs[0]
    _, reward, terminated, _, info = env.step(np.array([1.0, 1.0], dtype=np.float32))
    assert reward == pytest.approx(-0.1 * env.dt) and not terminated
    # full speed east: the centre enters (0, 1), a free cell, then turn south into the treasure
    for _ in range(200):
        obs, reward, terminated, _, info = env.step([1.0, 1.0])
        if info["cell"] == (0, 1):
            break
    assert obs[0] > x0 and info["cell"] == (0, 1)
    with pytest.raises(ValueError, match="two finite wheel commands"):
        env.step([np.nan, 0.0])
    with pytest.raises(ValueError, match="two finite wheel commands"):
        env.step([1.0])


def test_continuous_env_trap_event():
    env = TreasureMazeEnv("seed", reset_noise_scale=0.0)
    env.reset(seed=0, options={"start_cell": (1, 0)})  # facing east, the trap (1, 1) ahead
    for _ in range(300):
        _, reward, terminated, _, info = env.step([0.5, 0.5])
        if terminated:
            break
    assert terminated and reward == -10.0 and info["cell"] == (1, 1)


def test_wheel_commands_reverse_rather_than_turn_round():
    ctl = MoveController()
    left, right = wheel_commands(-0.5, 0.0, 0.0, ctl, 0.115, 0.8)  # setpoint straight behind
    assert left < 0 and right < 0 and left == pytest.approx(right)
    left, right = wheel_commands(0.5, 0.0, 0.0, ctl, 0.115, 0.8)  # straight ahead
    assert left > 0 and right > 0 and left == pytest.approx(right)
    left, right = wheel_commands(0.0, 0.5, 0.0, ctl, 0.115, 0.8)  # to the left: turn on the spot
    assert left == pytest.approx(-right) and right > 0
    assert max(abs(c) for c in wheel_commands(3.0, 0.2, 0.0, ctl, 0.115, 0.8)) <= 1.0


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_rgb_array_render(env_id):
    env = gym.make(env_id, layout="corridor", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 10  # a picture, not a blank
    env.close()


def test_invalid_arguments_fail_at_the_boundary():
    with pytest.raises(ValueError, match="render_mode"):
        make_grid_env("seed", render_mode="human")
    with pytest.raises(ValueError, match="camera"):
        make_grid_env("seed", camera="side")
    with pytest.raises(ValueError, match="neither a known name"):
        gym.make("maze_mujoco/TreasureMazeGrid-v0", layout="nope")
    env = make_grid_env("seed")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"0\.\.3"):
        env.step(7)


def test_layout_text_map_works_in_every_env():
    text = "S . #\n. X .\n. . T"
    for env_id in ENV_IDS:
        env = gym.make(env_id, layout=text)
        env.reset(seed=0)
        assert _inner(env).unwrapped.layout.grid == load_layout(text).grid


@pytest.mark.parametrize("obs", ["onehot", "twohot"])
@pytest.mark.parametrize("env_id", ENV_IDS[1:])
def test_every_observation_kind_passes_both_checkers(env_id, obs):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = _inner(gym.make(env_id, layout="walls", obs=obs))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        check_env(env, skip_render_check=True)
        sb3_checker.check_env(env, warn=True)
    layout = env.unwrapped.layout
    first, _ = env.reset(seed=0, options={"start_cell": (2, 1)})
    observe = env.get_wrapper_attr("observe")
    assert env.observation_space.contains(first) and np.array_equal(first, observe((2, 1)))
    assert observe.cell(first) == (2, 1) and first.sum() == (1 if obs == "onehot" else 2)
    assert first.shape == ((layout.n_rows * layout.n_cols,) if obs == "onehot"
                           else (layout.n_rows + layout.n_cols,))  # fmt: skip
    env.close()


def test_observations_are_exact_per_cell():
    from maze_mujoco.observations import CellObservation

    layout = load_layout("corridor")  # 3 x 9
    for kind in ("xy", "onehot", "twohot"):
        observe = CellObservation(layout, kind)
        seen = {observe(c).tobytes() for c in layout.free_cells}
        assert len(seen) == len(layout.free_cells)  # every cell its own observation
        assert all(observe.cell(observe(c)) == c for c in layout.free_cells)
    assert CellObservation(layout, "onehot")((1, 3)).argmax() == 1 * 9 + 3
    two = CellObservation(layout, "twohot")((2, 7))
    assert two[2] == two[3 + 7] == 1 and two.sum() == 2
    with pytest.raises(ValueError, match="obs must be one of"):
        CellObservation(layout, "pixels")
