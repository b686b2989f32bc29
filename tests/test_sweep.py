"""Sweeps on a local Ray: complete results, failing trials, resume, bad input before anything."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from maze_mujoco import cli
from maze_mujoco.sweep import parse_grid, parse_seeds, plan

pytest.importorskip("ray")

BUDGET = ["--grid", "max_moves=150"]
TOO_BIG = 2**62
"""A replay buffer no machine can allocate: the trial fails when it runs, not when planned."""


def rows(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv", newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_seeds_and_grids_parse_or_say_why():
    assert parse_seeds("0-3") == [0, 1, 2, 3] and parse_seeds("1,5,7-8") == [1, 5, 7, 8]
    for bad in ("3-1", "a", "1,1"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)
    assert parse_grid(["lr=1e-3,3e-3", "double-dqn=true,false", "policy_average=none,0.01"]) == {
        "lr": [1e-3, 3e-3], "double_dqn": [True, False], "policy_average": [None, 0.01],
    }  # fmt: skip
    for bad, why in (("nope=1", "not a training field"), ("lr=fast", "takes a float"),
                     ("seed=1,2", "use --seeds"), ("out=x", "not a training field"),
                     ("lr", "expected KEY=V1,V2")):  # fmt: skip
        with pytest.raises(ValueError, match=why):
            parse_grid([bad])


def test_a_plan_is_the_product_and_is_checked_before_it_runs():
    sweep = plan([0, 1], ["seed", "tiny"], {"gamma": [0.9, 0.99]}, env="ideal")
    assert len(sweep.trials) == 8 and len({t.name for t in sweep.trials}) == 8
    assert {t.group for t in sweep.trials} == {
        "seed gamma=0.9", "seed gamma=0.99", "tiny gamma=0.9", "tiny gamma=0.99"
    }  # fmt: skip
    cfg = sweep.config(sweep.trials[0], Path("/tmp/s"))
    assert (cfg.video, cfg.record, cfg.progress, cfg.env) == (False, False, False, "ideal")
    with pytest.raises(ValueError, match="--max-moves must be at least 1"):
        plan([0], ["seed"], {"max_moves": [10, 0]}, env="ideal")
    with pytest.raises(ValueError, match="neither a known name"):
        plan([0], ["nowhere"], {}, env="ideal")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--grid", "bogus=1,2"], "'bogus' is not a training field"),
        (["--grid", "lr=x"], "lr takes a float"),
        (["--seeds", "9-2"], "--seeds '9-2'"),
        (["--layout", "nowhere"], "neither a known name"),
        (["--cpus-per-trial", "0"], "--cpus-per-trial must be at least 1"),
    ],
)
def test_bad_input_is_one_line_before_ray_starts(args, message, tmp_path, capsys):
    out = tmp_path / "never"
    assert cli.main(["sweep", "--env", "ideal", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err and "Traceback" not in err
    assert not out.exists()


def test_a_local_sweep_gives_complete_results_and_resumes(tmp_path, capsys):
    """4 trials on the ideal env on a local Ray with 2 CPUs; one more fails when it runs."""
    out = tmp_path / "sweep"
    grid = ["--grid", f"buffer_size=20000,{TOO_BIG}", "--layout", "seed", "--layout", "tiny"]
    args = ["sweep", "--seeds", "0-1", "--env", "ideal", "--out", str(out), *BUDGET, *grid]
    assert cli.main(args) == 1  # some trials failed: not a success
    captured = capsys.readouterr()
    first = rows(out)
    assert len(first) == 8
    ok = [r for r in first if r["status"] == "ok"]
    failed = [r for r in first if r["status"] != "ok"]
    assert len(ok) == 4 and all(r["buffer_size"] == "20000" for r in ok)
    assert len(failed) == 4 and all(r["status"].startswith("error: ") for r in failed)
    assert all("too big" in r["status"] or "allocate" in r["status"] for r in failed)
    assert "4 trials failed" in captured.err and "sweep: 8/8 done" in captured.err
    for r in ok:
        assert r["solved"] in ("True", "False") and int(r["moves"]) <= 150
        assert (out / "runs" / r["trial"] / "metrics.json").is_file()
        assert float(r["wall_seconds"]) > 0 and r["all_cells_optimal_rate"] != ""
    summary = (out / "summary.md").read_text()
    assert "| seed max_moves=150 buffer_size=20000 | 2 | 0 |" in summary
    assert (out / "moves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    stamps = {r["trial"]: (out / "runs" / r["trial"] / "metrics.json").stat().st_mtime_ns
              for r in ok}  # fmt: skip
    assert cli.main([*args, "--resume"]) == 1  # the failed ones run again, and fail again
    captured = capsys.readouterr()
    assert "4 trials to run, 4 finished before" in captured.err
    assert len(rows(out)) == 8
    for name, stamp in stamps.items():  # the finished trials were not run again
        assert (out / "runs" / name / "metrics.json").stat().st_mtime_ns == stamp
    assert cli.main(args) == 2  # without --resume, an existing sweep is never overwritten
    assert "use --resume" in capsys.readouterr().err


def test_ctrl_c_keeps_the_finished_rows_and_says_how_to_resume(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "stopped"
    args = [sys.executable, "-m", "maze_mujoco.cli", "sweep", "--seeds", "0-5", "--env", "ideal",
            "--grid", "max_moves=200,20000", "--grid", "keep_going=true",
            "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and not (
        (out / "results.csv").is_file() and len(rows(out)) >= 2
    ):
        time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    kept = rows(out)
    assert 2 <= len(kept) < 12 and all(r["status"] == "ok" for r in kept)
    assert "--resume" in stdout and f"--out {out}" in stdout and "Traceback" not in stdout
