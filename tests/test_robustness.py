"""Bad input at every command line; atomic run files; signals, kill -9; hostile files; faults."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from maze_mujoco import cli
from maze_mujoco.atomic import atomic_write, atomic_write_text, temp_path
from maze_mujoco.checkpoint import CheckpointError, load_checkpoint
from maze_mujoco.cli import train as train_cli
from maze_mujoco.cli.train import main
from maze_mujoco.config import preset_config
from maze_mujoco.grid import GridMoves
from maze_mujoco.trainer import train
from maze_mujoco.vector import EnvPool

ROOT = Path(__file__).resolve().parents[1]
QUIET = ["--no-progress", "--no-video", "--no-record"]
LONG_RUN = ["--env", "ideal", "--max-moves", "1000000", "--keep-going", *QUIET]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A short trained ideal-env run folder: checkpoint, config, metrics, episode log."""
    out = tmp_path_factory.mktemp("robust") / "run"
    assert (
        main(["--env", "ideal", "--out", str(out), "--max-moves", "200", "--keep-going", *QUIET])
        == 0
    )
    return out


def files_under(folder: Path) -> set[Path]:
    return set(folder.rglob("*"))


def call(fn, args: list[str], capsys) -> tuple[int, str]:
    """Run a command's main in-process: its exit status (argparse's too) and its stderr."""
    try:
        rc = fn(args)
    except SystemExit as exit_:
        rc = exit_.code
    return rc, capsys.readouterr().err


def assert_one_line_error(rc: int, err: str, message: str) -> None:
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in err, err
    assert message in lines[0], err


# --- every command line, bad input ---------------------------------------------------------


def _bad_train_args(tmp: Path, run: Path) -> dict[str, tuple[list[str], str]]:
    blocker = tmp / "a-file"
    blocker.write_text("not a folder")
    bad_layout = tmp / "bad.txt"
    bad_layout.write_text("S.\n.Q\n")
    cut = tmp / "cut.pt"
    cut.write_bytes((run / "checkpoint.pt").read_bytes()[:1000])
    (tmp / "empty").mkdir()
    (tmp / "no-checkpoint").mkdir()
    (tmp / "no-checkpoint" / "config.json").write_text("{}")
    return {
        "unknown layout": (["--layout", "nowhere"], "neither a known name"),
        "layout text": (["--layout", "S.#"], "between 2 and 32"),
        "layout file": (["--layout", str(bad_layout)], "unknown character 'Q'"),
        "negative moves": (["--max-moves", "-5"], "--max-moves must be at least 1"),
        "zero checkpoint-every": (["--checkpoint-every", "0"], "--checkpoint-every must be"),
        "zero eval episodes": (["--eval-episodes", "0"], "--eval-episodes must be"),
        "negative lr": (["--lr", "-1"], "--lr must be a positive number"),
        "nan lr": (["--lr", "nan"], "--lr must be a positive number"),
        "gamma": (["--gamma", "2"], "--gamma must be in [0, 1]"),
        "not a number": (["--max-moves", "abc"], "invalid int value: 'abc'"),
        "unknown flag": (["--bogus"], "unrecognized arguments: --bogus"),
        "out under a file": (["--out", str(blocker / "run")], "cannot write the run folder"),
        "out under /proc": (["--out", "/proc/maze-run"], "cannot write the run folder"),
        "resume missing": (["--resume", str(tmp / "nothing")], "no checkpoint at"),
        "resume empty folder": (["--resume", str(tmp / "empty")], "no checkpoint at"),
        "resume before first checkpoint": (
            ["--resume", str(tmp / "no-checkpoint")],
            "stopped before its first checkpoint",
        ),
        "resume cut off": (["--resume", str(cut)], "not a complete checkpoint"),
        "resume other layout": (["--resume", str(run), "--layout", "tiny"], "another layout"),
        "resume other network": (["--resume", str(run), "--hidden-size", "64"], "network shape"),
    }


TRAIN_CASES = [
    "unknown layout", "layout text", "layout file", "negative moves", "zero checkpoint-every",
    "zero eval episodes", "negative lr", "nan lr", "gamma", "not a number", "unknown flag",
    "out under a file", "out under /proc", "resume missing", "resume empty folder",
    "resume before first checkpoint", "resume cut off", "resume other layout",
    "resume other network",
]  # fmt: skip


@pytest.mark.parametrize("case", TRAIN_CASES)
def test_train_rejects_bad_input_before_training(case, run_dir, tmp_path, capsys, monkeypatch):
    args, message = _bad_train_args(tmp_path, run_dir)[case]
    before = files_under(tmp_path)
    run_before = {p: p.stat().st_mtime_ns for p in run_dir.iterdir()}

    def no_training(run):
        raise AssertionError("training started")

    monkeypatch.setattr(train_cli, "train_run", no_training)
    out = [] if "--out" in args or "--resume" in args else ["--out", str(tmp_path / "new")]
    rc, err = call(main, ["--env", "ideal", *out, *args, *QUIET], capsys)
    assert_one_line_error(rc, err, message)
    assert files_under(tmp_path) == before  # no run folder, no temp file
    assert {p: p.stat().st_mtime_ns for p in run_dir.iterdir()} == run_before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_train_rejects_a_read_only_out_folder(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        rc, err = call(main, ["--env", "ideal", "--out", str(locked / "run"), *QUIET], capsys)
    finally:
        locked.chmod(0o700)
    assert_one_line_error(rc, err, "cannot write the run folder")


def _bad_command_args(tmp: Path, run: Path) -> dict[str, tuple[list[str], str]]:
    blocker = tmp / "a-file"
    blocker.write_text("not a folder")
    (tmp / "folder").mkdir()
    cut = tmp / "cut.pt"
    cut.write_bytes((run / "checkpoint.pt").read_bytes()[:1000])
    bad_layout = tmp / "bad.txt"
    bad_layout.write_text("S.#\n")
    ck, folder = str(run), str(tmp / "folder")
    out = {"render": str(tmp / "x.mp4"), "record": str(tmp / "x.rrd")}
    cases: dict[str, tuple[list[str], str]] = {
        "evaluate missing": (["evaluate", str(tmp / "none.pt")], "no checkpoint at"),
        "evaluate empty folder": (["evaluate", folder], "no checkpoint at"),
        "evaluate cut off": (["evaluate", str(cut)], "not a complete checkpoint"),
        "evaluate zero episodes": (["evaluate", ck, "--episodes", "0"], "--episodes must be"),
        "evaluate not a number": (["evaluate", ck, "--episodes", "x"], "invalid int value"),
        "evaluate no checkpoint": (["evaluate"], "the following arguments are required"),
        "export bad layout": (["export-scene", "--layout", str(bad_layout)], "between 2 and 32"),
        "export under a file": (["export-scene", "-o", str(blocker / "m.xml")], "is not a folder"),
        "export into a folder": (["export-scene", "-o", folder], "it is a folder"),
        "export under /proc": (["export-scene", "-o", "/proc/m.xml"], "cannot write"),
    }
    for cmd, path in out.items():
        cases |= {
            f"{cmd} under a file": ([cmd, ck, "-o", str(blocker / "x")], "is not a folder"),
            f"{cmd} into a folder": ([cmd, ck, "-o", folder], "it is a folder"),
            f"{cmd} under /proc": ([cmd, ck, "-o", "/proc/x"], "cannot write /proc/x"),
            f"{cmd} cut off": ([cmd, str(cut), "-o", path], "not a complete checkpoint"),
            f"{cmd} missing": ([cmd, str(tmp / "none"), "-o", path], "no checkpoint at"),
            f"{cmd} zero episodes": ([cmd, "--episodes", "0", "-o", path], "must be at least 1"),
            f"{cmd} zero moves": ([cmd, "--max-moves", "0", "-o", path], "must be at least 1"),
            f"{cmd} negative moves": ([cmd, "--max-moves", "-3", "-o", path], "at least 1"),
            f"{cmd} bad layout": ([cmd, "--layout", str(bad_layout), "-o", path], "between 2"),
        }
    cases |= {
        "render other layout": (
            ["render", ck, "--layout", "tiny", "-o", out["render"]],
            "--layout",
        ),
        "render zero width": (["render", "--width", "0", "-o", out["render"]], "video width"),
        "render bad fps": (["render", "--fps", "7", "-o", out["render"]], "fps must divide"),
        "record other layout": (
            ["record", ck, "--layout", "tiny", "-o", out["record"]],
            "not the layout the checkpoint was trained on",
        ),
        "record epsilon": (["record", ck, "--epsilon", "2", "-o", out["record"]], "epsilon"),
        "record camera fps": (["record", "--camera-fps", "0", "-o", out["record"]], "camera_fps"),
        "unknown command": (["bogus"], "unknown command"),
    }
    return cases


COMMAND_CASES = [
    "evaluate missing", "evaluate empty folder", "evaluate cut off", "evaluate zero episodes",
    "evaluate not a number", "evaluate no checkpoint", "export bad layout", "export under a file",
    "export into a folder", "export under /proc",
    *(f"{cmd} {what}" for cmd in ("render", "record") for what in (
        "under a file", "into a folder", "under /proc", "cut off", "missing", "zero episodes",
        "zero moves", "negative moves", "bad layout",
    )),
    "render other layout", "render zero width", "render bad fps", "record other layout",
    "record epsilon", "record camera fps",
]  # fmt: skip


@pytest.mark.parametrize("case", COMMAND_CASES)
def test_commands_reject_bad_input_with_one_line(case, run_dir, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # export-scene's default output lands here, if anywhere
    args, message = _bad_command_args(tmp_path, run_dir)[case]
    before = files_under(tmp_path)
    rc, err = call(cli.main, args, capsys)
    assert_one_line_error(rc, err, message)
    assert files_under(tmp_path) == before


def test_unknown_command_exits_nonzero(capsys):
    rc, err = call(cli.main, ["bogus"], capsys)
    assert rc == 2 and "unknown command 'bogus'" in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["-m", "maze_mujoco.cli", "record", "{run}", "-o", "/proc/x.rrd"], "cannot write"),
        ([str(ROOT / "train.py"), "--resume", "{run}/config.json"], "not a complete checkpoint"),
    ],
)
def test_real_processes_fail_without_a_traceback(argv, message, run_dir):
    argv = [a.replace("{run}", str(run_dir)) for a in argv]
    result = subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=120)
    assert_one_line_error(result.returncode, result.stderr, message)


# --- atomic writes -------------------------------------------------------------------------


def test_atomic_write_keeps_the_old_file_when_a_write_fails(tmp_path):
    path = tmp_path / "metrics.json"
    atomic_write_text(path, "old")

    def half_then_fail(f):
        f.write(b"new but cut")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(path, half_then_fail)
    assert path.read_text() == "old" and not temp_path(path).exists()


def test_atomic_write_fsyncs_the_file_and_its_folder(tmp_path, monkeypatch):
    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.fstat(fd).st_mode), real(fd)))
    atomic_write_text(tmp_path / "config.json", "{}")
    assert len(synced) == 2 and os.path.stat.S_ISDIR(synced[1])  # the file, then the folder
    assert (tmp_path / "config.json").read_text() == "{}"


def test_run_files_go_through_the_atomic_writer(tmp_path, monkeypatch):
    written = []
    real = atomic_write

    def spy(path, write):
        written.append(Path(path).name)
        return real(path, write)

    monkeypatch.setattr("maze_mujoco.atomic.atomic_write", spy)
    out = tmp_path / "run"
    assert (
        main(["--env", "ideal", "--out", str(out), "--max-moves", "60", "--keep-going", *QUIET])
        == 0
    )
    assert {"checkpoint.pt", "metrics.json", "config.json"} <= set(written)
    assert not list(out.glob("*.tmp"))


# --- damaged and hostile checkpoints -------------------------------------------------------


@pytest.mark.parametrize("tenth", range(10))
def test_a_checkpoint_cut_off_anywhere_is_a_clear_error(tenth, run_dir, tmp_path):
    data = (run_dir / "checkpoint.pt").read_bytes()
    cut = tmp_path / "checkpoint.pt"
    cut.write_bytes(data[: len(data) * tenth // 10])
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(cut)
    message = str(info.value)
    assert "not a complete checkpoint" in message and len(message.splitlines()) == 1
    assert info.value.__context__ is None or info.value.__suppress_context__  # no torch trace


def test_a_leftover_temp_file_never_shadows_the_good_checkpoint(run_dir, tmp_path, capsys):
    copy = tmp_path / "run"
    copy.mkdir()
    for p in run_dir.iterdir():
        (copy / p.name).write_bytes(p.read_bytes())
    good = load_checkpoint(copy)["agent"]["moves"]
    temp_path(copy / "checkpoint.pt").write_bytes(b"half a save")  # what a kill -9 leaves
    assert load_checkpoint(copy)["agent"]["moves"] == good
    assert main(["--resume", str(copy), "--max-moves", str(good + 20), *QUIET]) == 0
    assert load_checkpoint(copy)["agent"]["moves"] == good + 20
    assert not temp_path(copy / "checkpoint.pt").exists()  # replaced by the next save


class Exploit:
    """Unpickling this would run a shell command that creates ``marker``."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.mark.parametrize("how", ["torch.save", "torch legacy", "pickle", "inside a checkpoint"])
def test_a_malicious_pickle_is_refused_and_never_run(how, run_dir, tmp_path, capsys):
    marker = tmp_path / "pwned"
    evil = tmp_path / "checkpoint.pt"
    if how == "torch.save":
        torch.save({"format": "maze-mujoco-dqn", "payload": Exploit(marker)}, evil)
    elif how == "torch legacy":
        torch.save(Exploit(marker), evil, _use_new_zipfile_serialization=False)
    elif how == "pickle":
        evil.write_bytes(pickle.dumps(Exploit(marker)))
    else:
        data = load_checkpoint(run_dir)
        data["trainer"]["hook"] = Exploit(marker)
        torch.save(data, evil)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(evil)
    assert "refused" in str(info.value) or "plain pickle" in str(info.value)
    assert len(str(info.value).splitlines()) == 1
    rc, err = call(cli.main, ["evaluate", str(evil)], capsys)
    assert_one_line_error(rc, err, str(evil))
    assert not marker.exists()


# --- signals and kill -9 -------------------------------------------------------------------


def _wait_for(path: Path, proc: subprocess.Popen, limit: float = 120.0) -> None:
    deadline = time.monotonic() + limit
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.05)


def _rows(run: Path) -> int:
    return len((run / "episodes.csv").read_text().splitlines()) - 1


def _resume_grows(run: Path, capsys) -> None:
    """``--resume`` continues from the checkpoint: the move counter grows, the log stays whole."""
    moves = load_checkpoint(run)["agent"]["moves"]
    assert main(["--resume", str(run), "--max-moves", str(moves + 40), *QUIET]) == 0
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["moves"] == moves + 40 and metrics["stopped"] == "budget"
    assert _rows(run) == metrics["episodes"]
    capsys.readouterr()


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_saves_and_exits_cleanly_then_resume_continues(signum, code, tmp_path, capsys):
    out = tmp_path / "run"
    cmd = [sys.executable, str(ROOT / "train.py"), *LONG_RUN, "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, "--checkpoint-every", "100"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _wait_for(out / "checkpoint.pt", proc)
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    assert "interrupted: checkpoint saved" in stdout and "Traceback" not in stderr
    data = load_checkpoint(out)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stopped"] == "interrupted" == data["trainer"]["state"]["stopped"]
    assert metrics["moves"] == data["agent"]["moves"] > 0
    assert _rows(out) == metrics["episodes"]
    _resume_grows(out, capsys)


def test_signal_handlers_are_restored_after_training(tmp_path):
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    assert main(["--env", "ideal", "--out", str(tmp_path / "r"), "--max-moves", "30", *QUIET]) == 0
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


KILLED_DURING_SAVE = """
import os, signal, sys
import torch
real, saves = torch.save, []
def save(obj, f):  # the third checkpoint save writes half its bytes, then the process is killed
    if "checkpoint" not in str(getattr(f, "name", "")):
        return real(obj, f)  # best.pt
    saves.append(1)
    if len(saves) == 3:
        real(obj, f)
        f.flush()
        f.truncate(f.tell() // 2)
        f.flush()
        os.kill(os.getpid(), signal.SIGKILL)
    real(obj, f)
torch.save = save
from maze_mujoco.cli.train import main
sys.exit(main(sys.argv[1:]))
"""


def test_killed_during_a_save_the_last_good_checkpoint_survives(tmp_path, capsys):
    out = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "-c", KILLED_DURING_SAVE, *LONG_RUN, "--out", str(out),
         "--checkpoint-every", "50"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == -signal.SIGKILL, result.stderr
    assert temp_path(out / "checkpoint.pt").stat().st_size > 0  # the cut-off save
    assert load_checkpoint(out)["agent"]["moves"] == 100  # the second save, whole
    _resume_grows(out, capsys)
    assert not temp_path(out / "checkpoint.pt").exists()


@pytest.mark.parametrize("delay", [random.Random(7).uniform(0.5, 4.0) for _ in range(3)])
def test_kill_9_at_a_random_moment_leaves_a_resumable_run(delay, tmp_path, capsys):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), *LONG_RUN, "--out", str(out),
         "--checkpoint-every", "20"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(delay)  # not a timing assertion: only where the kill lands
    proc.kill()
    proc.communicate(timeout=60)
    if (out / "checkpoint.pt").exists():
        load_checkpoint(out)
        _resume_grows(out, capsys)
    elif out.exists():
        with pytest.raises(CheckpointError, match="no checkpoint|stopped before"):
            load_checkpoint(out)
        rc, err = call(main, ["--resume", str(out), *QUIET], capsys)
        assert_one_line_error(rc, err, "no checkpoint")


def test_resume_trims_an_episode_log_that_ran_ahead(run_dir, tmp_path, capsys):
    copy = tmp_path / "run"
    copy.mkdir()
    for p in run_dir.iterdir():
        (copy / p.name).write_bytes(p.read_bytes())
    with open(copy / "episodes.csv", "a", newline="") as f:
        f.write("9998,1,1,0,timeout,0,0,x,0\r\n9999,2,1")  # rows past the checkpoint, a half row
    _resume_grows(copy, capsys)


# --- faults during training ----------------------------------------------------------------


def test_no_fault_crashes_a_training_run(monkeypatch):
    """Every 7th move diverges, every 11th is pushed over: each such move ends truncated with
    its reason, the next episode starts clean, and the run trains to its budget."""
    real, faults, count, reasons = GridMoves.step, [], [0], []

    def faulty_step(self, action):
        count[0] += 1
        kind = "diverge" if count[0] % 7 == 0 else "push" if count[0] % 11 == 0 else None
        fired = []

        def fault(base):
            fired.append(True)
            if kind == "diverge" and len(fired) == 3:
                base.data.qvel[:] = 1e12
            elif kind == "push":
                base.data.xfrc_applied[base.body, 3] = 3.0

        if kind is not None:
            self.listeners.append(fault)
        try:
            result = real(self, action)
        finally:
            self.listeners.clear()
            self.base.data.xfrc_applied[:] = 0.0
        if "truncation_reason" in result[4]:
            reasons.append(result[4]["truncation_reason"])
        if len(fired) >= 3:  # a blocked move runs no physics, so nothing fired
            faults.append((kind, result[2], result[3], result[4]))
        return result

    monkeypatch.setattr(GridMoves, "step", faulty_step)
    cfg = preset_config(
        "default", env="physical", max_moves=300, keep_going=True, eval_episodes=1, progress=False
    )
    agent, metrics = train(cfg)
    assert metrics["moves"] == agent.moves == 300 and metrics["stopped"] == "budget"
    # counted as faults, not called time-outs (``reasons`` also holds the eval env's moves)
    assert 10 <= metrics["faults"] <= len(reasons)
    diverged = [f for f in faults if f[0] == "diverge"]
    pushed = [f for f in faults if f[0] == "push"]
    assert len(diverged) >= 10 and len(pushed) >= 5
    for _, terminated, truncated, info in diverged:
        assert truncated and not terminated and "physics" in info["truncation_reason"]
    tipped = [info for _, term, _, info in pushed if "tipped" in info.get("truncation_reason", "")]
    assert tipped and all(not info["upright"] for info in tipped)
    assert all(trunc or term for _, term, trunc, _ in pushed)
    stored = agent.buffer.obs[: len(agent.buffer)], agent.buffer.next_obs[: len(agent.buffer)]
    assert all(np.isfinite(a).all() and (a >= 0).all() and (a <= 1).all() for a in stored)


def test_a_killed_worker_is_a_clear_error_and_the_run_resumes(tmp_path, capsys, monkeypatch):
    """An env worker killed mid-run (out of memory, kill -9): one line naming it, the run saved."""
    real_send, sends = EnvPool.send, [0]

    def send(self, i, obs, action):
        sends[0] += 1
        if sends[0] == 150 and self.in_workers:
            os.kill(self._procs[1].pid, signal.SIGKILL)
        real_send(self, i, obs, action)

    monkeypatch.setattr(EnvPool, "send", send)
    out = tmp_path / "run"
    argv = ["--env", "ideal", "--envs", "2", "--out", str(out), "--max-moves", "600", *QUIET]
    assert main([*argv, "--keep-going"]) == 1
    err = capsys.readouterr().err
    assert "the worker of env 1" in err and "killed by signal 9" in err, err
    assert "--resume" in err and "Traceback" not in err
    saved = load_checkpoint(out / "checkpoint.pt")
    assert 100 < saved["agent"]["moves"] < 600
    monkeypatch.setattr(EnvPool, "send", real_send)
    assert main(["--resume", str(out), "--max-moves", "700", *QUIET]) == 0


# --- command lines from nested configs ----------------------------------------------------


@dataclasses.dataclass
class Inner:
    """Physics ranges."""

    low: float = 0.5
    """Lowest scale."""
    kind: str | None = dataclasses.field(default=None, metadata={"choices": ("a", "b")})
    """An optional choice."""


@dataclasses.dataclass
class Outer:
    """A run."""

    seed: int = 0
    """The seed."""
    inner: Inner = dataclasses.field(default_factory=Inner)
    """The physics."""


def test_nested_dataclass_configs_become_dotted_flags(capsys):
    from maze_mujoco.cli.args import config_from_args, config_parser

    parser = config_parser(Outer, "prog")
    cfg = config_from_args(Outer, parser.parse_args(["--inner.low", "0.25", "--inner.kind", "b"]))
    assert cfg == Outer(seed=0, inner=Inner(low=0.25, kind="b"))
    assert config_from_args(Outer, parser.parse_args([])) == Outer()
    text = parser.format_help()
    assert "--inner.low FLOAT" in text and "Lowest scale" in text and "inner: The physics" in text
    assert "--inner.kind {a,b}" in text and "None" not in text.replace("(default: none)", "")
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args(["--inner.kind", "c"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and len(err.strip().splitlines()) == 1
    assert err.startswith("prog: error:") and "invalid choice" in err


def test_an_optional_choice_reads_as_optional(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["evaluate", "--help"])
    text = capsys.readouterr().out
    assert exit_info.value.code == 0
    assert "--env {physical,ideal}" in text and "{None" not in text


def test_a_version_1_checkpoint_loads_as_a_policy_and_refuses_to_resume(tmp_path, capsys):
    from maze_mujoco.policy import load_policy

    new = tmp_path / "new"
    assert main(["--env", "ideal", "--obs", "xy", "--out", str(new), "--max-moves", "150",
                 "--keep-going", *QUIET]) == 0  # fmt: skip
    data = load_checkpoint(new / "checkpoint.pt")  # as 0.1 wrote them: no obs, no network kind
    old = tmp_path / "old"
    old.mkdir()
    net = data["network"]
    del data["config"]["obs"]
    data["version"] = 1
    data["network"] = {"obs_dim": 2, "n_actions": 4, "hidden_size": net["hidden_size"]}
    torch.save(data, old / "checkpoint.pt")
    policy = load_policy(old)
    assert policy.network.spec["kind"] == "mlp" and policy(np.zeros(2)).shape == (4,)
    rc, err = call(main, ["--resume", str(old), *QUIET], capsys)
    assert_one_line_error(rc, err, "cannot resume")
