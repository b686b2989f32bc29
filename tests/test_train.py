"""The trainer end to end: solving, run folders, checkpoints, resume, errors, determinism."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from maze_mujoco import agent as agent_module
from maze_mujoco.checkpoint import CheckpointError, load_checkpoint
from maze_mujoco.cli.evaluate import main as evaluate_main
from maze_mujoco.cli.train import main
from maze_mujoco.config import PRESETS, TrainConfig, preset_config
from maze_mujoco.evaluation import optimal_share, progress_word
from maze_mujoco.layout import load_layout
from maze_mujoco.observations import CellObservation
from maze_mujoco.policy import load_policy
from maze_mujoco.trainer import train

ROOT = Path(__file__).resolve().parents[1]
RUN_FILES = {"checkpoint.pt", "best.pt", "config.json", "metrics.json", "episodes.csv"}
QUIET = ["--no-progress", "--no-video", "--no-record"]


def ideal(**kw) -> TrainConfig:
    return preset_config(kw.pop("preset", "default"), env="ideal", progress=False, **kw)


@pytest.fixture(scope="module")
def ideal_run(tmp_path_factory) -> Path:
    """One short ideal-env run through ``main``, shared by the checkpoint tests."""
    out = tmp_path_factory.mktemp("runs") / "ideal"
    assert main(["--env", "ideal", "--out", str(out), *QUIET]) == 0
    return out


# --- pure pieces ---------------------------------------------------------------------------


def test_the_bfs_policy_is_optimal_on_every_cell():
    layout = load_layout("maze7")
    best = {c: layout.optimal_actions(c)[0] for c in layout.free_cells}
    assert optimal_share(best, layout) == 1.0
    always_up = dict.fromkeys(layout.free_cells, 0)
    share = optimal_share(always_up, layout)
    expected = sum(0 in layout.optimal_actions(c) for c in layout.solvable_cells)
    assert share == expected / len(layout.solvable_cells) < 1.0


def test_progress_words_follow_the_returns():
    assert progress_word([], solved=False) == "still learning"
    assert progress_word([-10.0] * 40, solved=False) == "still learning"
    assert progress_word([-10.0] * 20 + [-5.0] * 20, solved=False) == "improving"
    assert progress_word([-10.0] * 20 + [9.0] * 20, solved=False) == "progressing well"
    assert progress_word([-10.0] * 5, solved=True) == "solved"


def test_seed_preset_is_the_tutorials_hyperparameters():
    cfg = preset_config("seed")
    assert (cfg.lr, cfg.gamma, cfg.epsilon_start, cfg.epsilon_end, cfg.epsilon_decay) == (
        1e-3, 0.99, 1.0, 0.1, 0.995
    )  # fmt: skip
    assert (cfg.batch_size, cfg.target_sync_every, cfg.buffer_size, cfg.learning_starts) == (
        64, 500, 20_000, 1_000
    )  # fmt: skip
    assert cfg.gradient_steps == 1 and not cfg.double_dqn and cfg.hidden_size == 128
    assert set(PRESETS) == {"default", "seed"}
    assert preset_config("seed", lr=5e-4).lr == 5e-4


# --- training ------------------------------------------------------------------------------


def test_the_default_preset_solves_the_ideal_seed_maze_from_every_cell():
    agent, metrics = train(ideal(max_moves=8_000, seed=0, eval_episodes=1))
    assert metrics["solved"] and metrics["stopped"] == "solved"
    assert metrics["moves_to_solve"] == metrics["first_solved_at_move"] == agent.moves <= 8_000
    start, every = metrics["eval"]["start"], metrics["eval"]["all_cells"]
    assert start["path_length"] == start["optimal_moves"] == 8
    assert start["success_rate"] == 1.0 and start["env"] == "ideal"
    assert every["optimal_rate"] == every["success_rate"] == 1.0  # solved means every cell


def test_the_seed_preset_is_judged_by_the_same_rule():
    """The tutorial's input and hyperparameters: solved only if optimal from every cell."""
    _, metrics = train(ideal(preset="seed", max_moves=3_000, seed=0, eval_episodes=1))
    every = metrics["eval"]["all_cells"]
    assert metrics["network"]["obs_shape"] == [2]  # the tutorial's normalised (row, col)
    assert metrics["solved"] == (every["optimal_rate"] == 1.0 and metrics["stopped"] == "solved")


def test_time_outs_are_not_stored_as_terminal():
    """With a 3-move time limit most episodes time out; only treasure/trap may be terminal."""
    layout = load_layout("seed")
    agent, _ = train(ideal(max_moves=400, max_episode_moves=3, keep_going=True, eval_episodes=1))
    buf = agent.buffer
    cells = [CellObservation(layout, "onehot").cell(o) for o in buf.next_obs[: len(buf)]]
    terminal = np.array([layout.is_terminal(c) for c in cells])
    assert np.array_equal(buf.terminated[: len(buf)].astype(bool), terminal)
    assert (~terminal).sum() > 300


def test_same_seed_same_weights():
    cfg = ideal(max_moves=300, keep_going=True, eval_episodes=1, seed=3)
    a, m1 = train(cfg)
    b, m2 = train(cfg)
    for k, v in a.online.state_dict().items():
        assert torch.equal(v, b.online.state_dict()[k]), k
    assert m1["episodes"] == m2["episodes"] and m1["eval"] == m2["eval"]
    c, _ = train(ideal(max_moves=300, keep_going=True, eval_episodes=1, seed=4))
    assert not torch.equal(a.online.layers[0].weight, c.online.layers[0].weight)


def test_keep_going_trains_to_the_budget():
    agent, metrics = train(ideal(max_moves=600, keep_going=True, eval_episodes=1))
    assert agent.moves == 600 and metrics["stopped"] == "budget"


def test_physical_run_writes_a_complete_run_folder(tmp_path):
    out = tmp_path / "phys"
    args = ["--out", str(out), "--max-moves", "120", "--keep-going", "--eval-episodes", "1"]
    assert main([*args, "--no-progress"]) == 0  # with the video and the Rerun recordings
    outputs = {"episode.mp4", "episode.rrd", "training.rrd"}
    assert {p.name for p in out.iterdir()} == RUN_FILES | outputs
    assert all((out / name).stat().st_size > 1000 for name in outputs)
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("solved", "moves_to_solve", "wall_seconds", "episodes", "eval"):
        assert key in metrics
    assert metrics["env"] == "physical" and metrics["moves"] == 120
    assert metrics["eval"]["start"]["env"] == "physical"
    assert metrics["eval"]["all_cells"]["env"] == "ideal"
    assert json.loads((out / "config.json").read_text())["env"] == "physical"
    rows = (out / "episodes.csv").read_text().splitlines()
    assert rows[0].startswith("episode,moves") and len(rows) - 1 == metrics["episodes"]


# --- checkpoints ---------------------------------------------------------------------------


def test_checkpoint_round_trip(ideal_run):
    data = load_checkpoint(ideal_run)
    metrics = json.loads((ideal_run / "metrics.json").read_text())
    assert data["agent"]["moves"] == metrics["moves"]
    assert data["trainer"]["state"]["episodes"] == metrics["episodes"]
    policy = load_policy(ideal_run / "checkpoint.pt")
    assert policy.layout.grid == load_layout("seed").grid and policy.config.env == "ideal"
    q = policy(policy.observe(policy.layout.start))
    assert q.shape == (4,) and q.dtype == np.float32
    acting = data["agent"]["average"]  # the default preset acts with the averaged weights
    assert all(torch.equal(v, policy.network.state_dict()[k]) for k, v in acting.items())
    cell = policy.layout.start
    for _ in range(policy.layout.optimal_moves):  # the solved policy walks the optimal path
        cell = policy.layout.move(cell, policy.action(policy.observe(cell)))
    assert cell == policy.layout.treasure


def test_resume_continues_the_counters(ideal_run, tmp_path):
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in RUN_FILES:
        (copy / name).write_bytes((ideal_run / name).read_bytes())
    before = json.loads((copy / "metrics.json").read_text())
    budget = before["moves"] + 50
    args = ["--resume", str(copy), "--keep-going", "--max-moves", str(budget), *QUIET]
    assert main(args) == 0
    after = json.loads((copy / "metrics.json").read_text())
    assert after["moves"] == budget and after["episodes"] >= before["episodes"]
    assert after["moves_to_solve"] == before["moves_to_solve"]
    rows = (copy / "episodes.csv").read_text().splitlines()
    assert len(rows) - 1 == after["episodes"]


def test_interrupt_saves_a_checkpoint(tmp_path, monkeypatch):
    real = agent_module.DQNAgent.observe

    def observe(self, *args):
        if self.moves == 77:
            raise KeyboardInterrupt
        return real(self, *args)

    monkeypatch.setattr(agent_module.DQNAgent, "observe", observe)
    out = tmp_path / "int"
    assert main(["--env", "ideal", "--out", str(out), *QUIET]) == 130
    data = load_checkpoint(out)
    assert data["agent"]["moves"] == 77
    assert json.loads((out / "metrics.json").read_text())["stopped"] == "interrupted"


def test_damaged_and_foreign_checkpoints_give_clear_errors(ideal_run, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes((ideal_run / "checkpoint.pt").read_bytes()[:500])
    with pytest.raises(CheckpointError, match="damaged"):
        load_policy(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match="not a maze-mujoco"):
        load_policy(other)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_policy(tmp_path / "missing.pt")
    data = load_checkpoint(ideal_run)
    data["network"]["hidden_size"] = 64
    shape = tmp_path / "shape.pt"
    torch.save(data, shape)
    with pytest.raises(CheckpointError, match="network shape"):
        load_policy(shape)


def test_resume_on_another_layout_is_refused(ideal_run, capsys):
    rc = main(["--resume", str(ideal_run), "--layout", "tiny", *QUIET])
    err = capsys.readouterr().err
    assert rc == 2 and "another layout" in err and "Traceback" not in err


def test_evaluate_prints_the_policy_map(ideal_run, capsys):
    assert evaluate_main([str(ideal_run), "--env", "ideal", "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "from the start (ideal): success 100%" in out and "T" in out
    assert any(arrow in out for arrow in "↑→↓←")
    assert evaluate_main([str(ideal_run / "checkpoint.pt"), "--json", "--env", "ideal"]) == 0
    assert json.loads(capsys.readouterr().out)["start"]["optimal_moves"] == 8


# --- bad input -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--layout", "nowhere"], "neither a known name"),
        (["--max-moves", "0"], "--max-moves must be at least 1"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(args, message, tmp_path, capsys):
    rc = main(["--env", "ideal", "--out", str(tmp_path / "x"), *args, *QUIET])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_existing_run_folder_is_never_overwritten(ideal_run, capsys):
    before = (ideal_run / "checkpoint.pt").read_bytes()
    assert main(["--env", "ideal", "--out", str(ideal_run), *QUIET]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (ideal_run / "checkpoint.pt").read_bytes() == before


def test_unwritable_out_and_missing_checkpoint(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["--env", "ideal", "--out", str(blocker / "run"), *QUIET]) == 2
    assert "cannot write the run folder" in capsys.readouterr().err
    assert evaluate_main([str(tmp_path / "nothing.pt")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert main(["--resume", str(tmp_path / "nothing"), *QUIET]) == 2


def test_train_py_is_a_thin_entry_point():
    result = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), "--help"], capture_output=True, text=True
    )
    assert result.returncode == 0
    assert "--preset {default,seed}" in result.stdout and "--env {physical,ideal}" in result.stdout
    assert "Gradient steps after every move" in result.stdout
    assert len((ROOT / "train.py").read_text().splitlines()) <= 6


# --- solved from every cell, and staying solved --------------------------------------------


def test_metrics_say_when_it_first_solved_and_whether_it_stayed(tmp_path):
    out = tmp_path / "kept"
    assert main(["--env", "ideal", "--out", str(out), "--keep-going", "--max-moves", "2500",
                 *QUIET]) == 0  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["first_solved_at_move"] is not None and m["first_solved_at_move"] < 2500
    assert m["moves_to_solve"] == m["first_solved_at_move"] and m["moves"] == 2500
    assert 0.0 <= m["solved_share_after_first"] <= 1.0
    every = m["eval"]["all_cells"]  # the final weights, always
    assert m["solved"] == (every["optimal_rate"] == 1.0 and m["eval"]["start"]["optimal_rate"] == 1)
    best = m["best"]
    assert (
        best["solved"] and best["move"] == m["first_solved_at_move"] and best["file"] == "best.pt"
    )


def test_evaluate_loads_the_best_weights_unless_told(tmp_path, capsys):
    out = tmp_path / "best"
    assert main(["--env", "ideal", "--out", str(out), "--keep-going", "--max-moves", "1500",
                 *QUIET]) == 0  # fmt: skip
    best = load_policy(out)
    last = load_policy(out, weights="last")
    assert best.source.endswith("best.pt") and last.source.endswith("checkpoint.pt")
    data = load_checkpoint(out / "best.pt")
    assert set(data["agent"]) == {"policy"} and data["trainer"]["best"]["solved"]
    for k, v in data["agent"]["policy"].items():
        assert torch.equal(v, best.network.state_dict()[k])
    capsys.readouterr()
    assert evaluate_main([str(out), "--env", "ideal", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["checkpoint"].endswith("best.pt")
    assert evaluate_main([str(out), "--env", "ideal", "--json", "--weights", "last"]) == 0
    assert json.loads(capsys.readouterr().out)["checkpoint"].endswith("checkpoint.pt")
    rc = main(["--resume", str(out / "best.pt"), *QUIET])
    assert rc == 2 and "holds only a policy" in capsys.readouterr().err


def test_keep_going_keeps_the_final_policy_optimal_from_every_cell():
    """Past solved, training on must not destroy the policy (the ideal env, a short run)."""
    _, m = train(ideal(keep_going=True, max_moves=4_000, seed=1, eval_episodes=1))
    assert m["first_solved_at_move"] is not None
    assert m["solved"] and m["eval"]["all_cells"]["optimal_rate"] == 1.0
