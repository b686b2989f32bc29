"""Sweeps on Ray Tune: one training run per point of a grid of seeds, layouts and config fields.

The driver expands the grid (:func:`plan`) into trials, each a full
:class:`~maze_mujoco.config.TrainConfig`, and checks every one before anything starts: a bad
key or value is one ``ValueError``. Ray Tune then runs them as one grid search, each trial in a
Ray worker calling :func:`maze_mujoco.experiment.run_experiment` into its own run folder
(``DIR/runs/<trial>``, the folder ``train.py`` writes). As each trial ends, the driver appends
its row to ``DIR/results.csv`` (a Tune callback), so a crash or Ctrl-C keeps every finished
row; ``--resume`` skips the trials that row says finished. At the end it writes
``DIR/summary.md`` (a row per configuration: solved share, median / p90 / max moves and wall
seconds) and ``DIR/moves.png`` (the moves-to-solve distribution per configuration).

Ray and matplotlib are the ``sweep`` extra (``pip install -e ".[sweep]"``): they are imported
only here, when a sweep runs, so ``python train.py`` never needs them.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import itertools
import json
import logging
import os
import statistics
import time
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from maze_mujoco.atomic import atomic_write_text
from maze_mujoco.config import TrainConfig, preset_config, validate_config
from maze_mujoco.envs import ENV_IDS
from maze_mujoco.layout import load_layout
from maze_mujoco.runs import prepare_run_dir

RESULTS_CSV, SUMMARY_MD, MOVES_PNG = "results.csv", "summary.md", "moves.png"

FIXED = ("seed", "layout", "preset", "env")
"""Fields with flags of their own (``--seeds``, ``--layout``, ``--preset``, ``--env``)."""
NOT_GRIDDED = ("out", "resume", "overwrite", "progress")
"""Fields a sweep sets itself."""

RESULT_FIELDS = (
    "trial", "seed", "layout", "preset", "env", "solved", "moves_to_solve", "wall_seconds",
    "wall_seconds_to_solve", "all_cells_optimal_rate", "final_return", "moves", "status",
)  # fmt: skip
"""The columns of ``results.csv`` after the grid's keys."""

Echo = Callable[[str], None]


def parse_seeds(text: str) -> list[int]:
    """``"0-39"``, ``"1,3,5"`` or ``"0-3,10"`` as a list of seeds; ``ValueError`` otherwise."""
    seeds: list[int] = []
    for part in text.split(","):
        low, dash, high = part.strip().partition("-")
        try:
            if dash:
                a, b = int(low), int(high)
                if b < a:
                    raise ValueError
                seeds += range(a, b + 1)
            else:
                seeds.append(int(low))
        except ValueError:
            raise ValueError(
                f"--seeds {text!r}: expected seeds like 0-39, 1,3,5 or 0-3,10"
            ) from None
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds {text!r} names a seed twice")
    return seeds


def _convert(name: str, text: str, annotation: Any) -> Any:
    """One grid value as the type of the field ``name``."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    optional = len(args) < len(typing.get_args(annotation))
    kind = args[0] if args else annotation
    if optional and text.lower() == "none":
        return None
    if kind is bool:
        if text.lower() in ("true", "1", "yes"):
            return True
        if text.lower() in ("false", "0", "no"):
            return False
        raise ValueError(f"--grid {name}={text}: {name} takes true or false")
    try:
        return kind(text)
    except ValueError:
        raise ValueError(f"--grid {name}={text}: {name} takes a {kind.__name__}") from None


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``KEY=V1,V2,...`` items as typed values per training field; ``ValueError`` naming the
    item for an unknown key, a repeated key or a value of the wrong type."""
    hints = typing.get_type_hints(TrainConfig)
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, eq, values = item.partition("=")
        key = key.strip().replace("-", "_")
        if not eq or not values:
            raise ValueError(f"--grid {item!r}: expected KEY=V1,V2,...")
        if key in FIXED:
            raise ValueError(f"--grid {item!r}: use --{key}s" if key == "seed" else
                             f"--grid {item!r}: use --{key}")  # fmt: skip
        if key not in names or key in NOT_GRIDDED:
            raise ValueError(f"--grid {item!r}: {key!r} is not a training field "
                             "(see python train.py --help)")  # fmt: skip
        if key in grid:
            raise ValueError(f"--grid {key} is given twice")
        grid[key] = [_convert(key, v.strip(), hints[key]) for v in values.split(",")]
    return grid


@dataclass(frozen=True)
class Trial:
    """One training run of a sweep: its name, seed, layout and the grid's values."""

    name: str
    seed: int
    layout: str
    values: dict[str, Any] = field(default_factory=dict)

    @property
    def group(self) -> str:
        """The configuration it belongs to: everything but the seed."""
        parts = [self.layout, *(f"{k}={v}" for k, v in self.values.items())]
        return " ".join(parts)


def trial_name(layout: str, preset: str, env: str, values: dict[str, Any], seed: int) -> str:
    """A trial's name from what it runs, so a resumed sweep finds its trials by content: the
    layout's name, a hash of the configuration, the seed (``seed-3f9a1c02-seed7``)."""
    key = json.dumps([layout, preset, env, sorted(values.items())], default=str)
    digest = hashlib.sha1(key.encode()).hexdigest()[:8]
    name = "".join(ch if ch.isalnum() else "_" for ch in load_layout(layout).name)[:24]
    return f"{name}-{digest}-seed{seed}"


@dataclass(frozen=True)
class SweepPlan:
    """What a sweep runs: the trials and the settings they share."""

    trials: tuple[Trial, ...]
    grid: dict[str, list[Any]]
    preset: str
    env: str
    video: bool = False
    record: bool = False
    cpus_per_trial: int = 1

    def config(self, trial: Trial, out: Path) -> TrainConfig:
        """The full training config of ``trial``, run into ``out/runs/<name>``."""
        return preset_config(
            self.preset, env=self.env, layout=trial.layout, seed=trial.seed,
            out=str(out / "runs" / trial.name), overwrite=True, progress=False,
            video=self.video, record=self.record, torch_threads=self.cpus_per_trial,
            **trial.values,
        )  # fmt: skip


def plan(
    seeds: list[int],
    layouts: list[str],
    grid: dict[str, list[Any]],
    preset: str = "default",
    env: str = "physical",
    video: bool = False,
    record: bool = False,
    cpus_per_trial: int = 1,
) -> SweepPlan:
    """Every trial of the product of ``layouts``, ``grid`` and ``seeds``, each checked.

    Raises ``ValueError`` for anything no trial could run with (a bad layout, env, preset or
    value), before any trial starts.
    """
    if env not in ENV_IDS:
        raise ValueError(f"--env must be one of {', '.join(ENV_IDS)}, got {env!r}")
    if cpus_per_trial < 1:
        raise ValueError(f"--cpus-per-trial must be at least 1, got {cpus_per_trial}")
    if not seeds or not layouts:
        raise ValueError("a sweep needs at least one seed and one layout")
    for layout in layouts:
        load_layout(layout)
    keys = list(grid)
    trials = []
    combos = list(itertools.product(*(grid[k] for k in keys)))
    for layout, combo, seed in itertools.product(layouts, combos, seeds):
        values = dict(zip(keys, combo, strict=True))
        trials.append(Trial(trial_name(layout, preset, env, values, seed), seed, layout, values))
    sweep = SweepPlan(tuple(trials), grid, preset, env, video, record, cpus_per_trial)
    for trial in trials:
        try:
            validate_config(sweep.config(trial, Path(".")))
        except (TypeError, ValueError) as err:
            raise ValueError(f"trial {trial.name} ({trial.group}): {err}") from None
    return sweep


# --- results -----------------------------------------------------------------------------------


def result_row(trial: Trial, plan_: SweepPlan, metrics: dict[str, Any] | None, status: str) -> dict:
    """One row of ``results.csv`` for ``trial``: its grid values, then :data:`RESULT_FIELDS`."""
    m = metrics or {}
    every = (m.get("eval") or {}).get("all_cells") or {}
    row = {
        **{k: trial.values[k] for k in plan_.grid},
        "trial": trial.name, "seed": trial.seed, "layout": trial.layout,
        "preset": plan_.preset, "env": plan_.env, "solved": m.get("solved", ""),
        "moves_to_solve": m.get("first_solved_at_move", ""),
        "wall_seconds": m.get("wall_seconds", ""),
        "wall_seconds_to_solve": m.get("wall_seconds_to_solve", ""),
        "all_cells_optimal_rate": every.get("optimal_rate", ""),
        "final_return": ((m.get("eval") or {}).get("start") or {}).get("mean_return", ""),
        "moves": m.get("moves", ""), "status": status,
    }  # fmt: skip
    return {k: "" if v is None else v for k, v in row.items()}


class ResultsFile:
    """``results.csv``: one row per finished trial, appended and flushed as each one ends."""

    def __init__(self, path: Path, fields: list[str]):
        self.path, self.fields = path, fields
        self.rows = read_results(path) if path.is_file() else []
        if path.is_file() and self.rows and list(self.rows[0]) != fields:
            raise ValueError(f"{path} holds another sweep's columns; use another --out")

    def add(self, row: dict[str, Any]) -> None:
        """Replace the row of ``row["trial"]`` (if any) and write the file whole, atomically."""
        self.rows = [r for r in self.rows if r["trial"] != row["trial"]] + [
            {k: str(v) for k, v in row.items()}
        ]
        self.rows.sort(key=lambda r: r["trial"])
        text = io.StringIO()
        writer = csv.DictWriter(text, self.fields, lineterminator="\n")
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write_text(self.path, text.getvalue())


def read_results(path: Path) -> list[dict[str, str]]:
    """The rows of a ``results.csv``."""
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _number(text: str) -> float | None:
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def _spread(values: list[float]) -> tuple[str, str, str]:
    if not values:
        return "-", "-", "-"
    values = sorted(values)
    p90 = values[min(len(values) - 1, round(0.9 * (len(values) - 1)))]
    return (f"{statistics.median(values):,.4g}", f"{p90:,.4g}", f"{values[-1]:,.4g}")


def group_of(row: dict[str, str], keys: list[str]) -> str:
    """A row's configuration: its layout and grid values (all but the seed)."""
    return " ".join([row["layout"], *(f"{k}={row[k]}" for k in keys)])


def write_summary(out: Path, plan_: SweepPlan, rows: list[dict[str, str]]) -> Path:
    """``summary.md``: per configuration, the solved share and the spread of moves and wall s."""
    keys = list(plan_.grid)
    groups: dict[str, list[dict[str, str]]] = {}
    for row in rows:
        groups.setdefault(group_of(row, keys), []).append(row)
    lines = [
        f"# Sweep: {len(rows)} trials, preset {plan_.preset}, env {plan_.env}",
        "",
        "Moves and wall seconds to first solved (optimal from every cell), over the trials "
        "that solved; wall seconds are each trial's own.",
        "",
        "| configuration | trials | failed | solved | moves median / p90 / max "
        "| wall s median / p90 / max |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, group in groups.items():
        ok = [r for r in group if r["status"] == "ok"]
        solved = [r for r in ok if r["solved"] == "True"]
        moves = [v for r in solved if (v := _number(r["moves_to_solve"])) is not None]
        wall = [v for r in solved if (v := _number(r["wall_seconds_to_solve"])) is not None]
        share = f"{len(solved)}/{len(ok)}" if ok else "-"
        lines.append(f"| {name} | {len(group)} | {len(group) - len(ok)} | {share} | "
                     f"{' / '.join(_spread(moves))} | {' / '.join(_spread(wall))} |")  # fmt: skip
    path = out / SUMMARY_MD
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def plot_moves(out: Path, plan_: SweepPlan, rows: list[dict[str, str]]) -> Path:
    """``moves.png``: the moves-to-solve distribution of each configuration (matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(plan_.grid)
    groups: dict[str, list[float]] = {}
    unsolved: dict[str, int] = {}
    for row in rows:
        name = group_of(row, keys)
        groups.setdefault(name, [])
        unsolved.setdefault(name, 0)
        moves = _number(row["moves_to_solve"])
        if row["status"] == "ok" and row["solved"] == "True" and moves is not None:
            groups[name].append(moves)
        elif row["status"] == "ok":
            unsolved[name] += 1
    names = list(groups)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.3 * len(names) + 2), 4.0), dpi=120)
    data = [groups[n] or [float("nan")] for n in names]
    ax.boxplot(data, showfliers=False)
    for i, values in enumerate(data, 1):
        jitter = [i + 0.12 * ((k * 0.618) % 1 - 0.5) for k in range(len(values))]
        ax.scatter(jitter, values, s=12, alpha=0.6, color="tab:blue", zorder=3)
    labels = [n.replace(" ", "\n") + f"\n{len(groups[n])} solved, {unsolved[n]} not"
              for n in names]  # fmt: skip
    ax.set_xticks(range(1, len(names) + 1), labels, fontsize=8)
    ax.set_ylabel("moves to solve (optimal from every cell)")
    ax.set_title(f"{len(rows)} trials, preset {plan_.preset}, env {plan_.env}")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = out / MOVES_PNG
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)
    return path


# --- running -----------------------------------------------------------------------------------


def trainable(config: dict[str, Any]) -> None:
    """A Tune trial: train one config (a dict of TrainConfig fields) and report its metrics."""
    from ray import tune

    from maze_mujoco.experiment import run_experiment

    cfg = TrainConfig(**config["trial"]["train"])
    metrics = run_experiment(cfg)
    tune.report({"metrics": metrics, "done": True})


def last_line(error: BaseException | str | None) -> str:
    """The one line that says why a trial failed: the original exception's last line."""
    text = str(error or "unknown error")
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    for line in reversed(lines):
        if ": " in line and not line.startswith(("File ", "(")):
            return line[:300]
    return (lines[-1] if lines else text)[:300]


def trial_error(trial: Any) -> str | None:
    """A failed Tune trial's error text: the driver's copy (written as the trial fails, before
    it is synced to the storage path), else the stored one."""
    path = trial.error_file
    if path and Path(path).is_file():
        return Path(path).read_text(encoding="utf-8", errors="replace")
    error = trial.get_error()
    return None if error is None else str(error)


@dataclass
class SweepResult:
    """What a sweep did."""

    out: Path
    rows: list[dict[str, str]]
    failed: list[str]
    skipped: int
    ray_start_seconds: float
    wall_seconds: float
    interrupted: bool = False
    files: list[Path] = field(default_factory=list)


def run_sweep(
    plan_: SweepPlan,
    out: Path,
    address: str | None = None,
    resume: bool = False,
    num_cpus: int | None = None,
    echo: Echo = print,
) -> SweepResult:
    """Run ``plan_``'s trials on Ray into ``out``; the rows of every trial that ended.

    ``address`` (or ``RAY_ADDRESS``) connects to a running cluster; without it a local Ray
    starts with ``num_cpus`` (default: this machine's cores) and stops at the end. With
    ``resume``, trials whose row in ``results.csv`` says ``ok`` are skipped.
    """
    import ray
    from ray import tune

    out = out.resolve()
    if out.exists() and any(out.iterdir()) and not resume:
        raise ValueError(f"sweep folder {out} already exists and is not empty; use --resume "
                         "to continue it, or another --out")  # fmt: skip
    prepare_run_dir(out, overwrite=True)
    fields = [*plan_.grid, *RESULT_FIELDS]
    results = ResultsFile(out / RESULTS_CSV, fields)
    done = {r["trial"] for r in results.rows if r["status"] == "ok"}
    todo = [t for t in plan_.trials if t.name not in done]
    by_name = {t.name: t for t in plan_.trials}
    counts = {"done": len(plan_.trials) - len(todo), "running": 0, "failed": 0}
    failed: list[str] = []

    def progress() -> None:
        echo(f"sweep: {counts['done']}/{len(plan_.trials)} done, {counts['running']} running, "
             f"{counts['failed']} failed")  # fmt: skip

    class Rows(tune.Callback):
        """Writes each trial's row the moment it ends, and the progress line."""

        def on_trial_start(self, iteration, trials, trial, **info):
            counts["running"] += 1
            progress()

        def on_trial_complete(self, iteration, trials, trial, **info):
            t = by_name[trial.config["trial"]["name"]]
            metrics = (trial.last_result or {}).get("metrics")
            results.add(result_row(t, plan_, metrics, "ok" if metrics else "no result"))
            counts["running"] -= 1
            counts["done"] += 1
            progress()

        def on_trial_error(self, iteration, trials, trial, **info):
            t = by_name[trial.config["trial"]["name"]]
            why = last_line(trial_error(trial))
            results.add(result_row(t, plan_, None, f"error: {why}"))
            failed.append(f"{t.name} ({t.group}, seed {t.seed}): {why} "
                          f"(traceback: {out / 'tune' / t.name / 'error.txt'})")  # fmt: skip
            counts["running"] -= 1
            counts["failed"] += 1
            counts["done"] += 1
            progress()

    # Tune's own loggers (TensorBoard, CSV, JSON per trial) and progress tables: the run folders
    # and results.csv say it all, and the progress line says where the sweep stands.
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    started = time.perf_counter()
    address = address or os.environ.get("RAY_ADDRESS")
    ours = not ray.is_initialized()
    if ours:
        # Workers import this package fresh: tell them where it is when it is not installed.
        root = str(Path(__file__).resolve().parents[1])
        path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
        kwargs: dict[str, Any] = {"runtime_env": {"env_vars": {"PYTHONPATH": path}}}
        if address:
            ray.init(address=address, **kwargs)
        else:
            # Ray starts workers at nice 15, below everything else; in a local sweep the
            # trials are the work, so they run at this process's priority.
            os.environ.setdefault("RAY_worker_niceness", "0")
            ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, **kwargs)
    ray_start = time.perf_counter() - started
    echo(f"ray: {'connected to ' + address if address else 'local'} in {ray_start:.1f} s, "
         f"{int(ray.cluster_resources().get('CPU', 0))} CPUs; {len(todo)} trials to run"
         + (f", {len(done)} finished before" if done else ""))  # fmt: skip
    interrupted = False
    t0 = time.perf_counter()
    # Tune logs every failed trial's traceback: the failure list says it in one line, and the
    # whole traceback stays in DIR/tune/<trial>/error.txt.
    tune_log = logging.getLogger("ray.tune")
    level = tune_log.level
    tune_log.setLevel(logging.CRITICAL)
    try:
        if todo:
            space = {"trial": tune.grid_search([
                {"name": t.name, "train": dataclasses.asdict(plan_.config(t, out))} for t in todo
            ])}  # fmt: skip
            tuner = tune.Tuner(
                tune.with_resources(trainable, {"cpu": plan_.cpus_per_trial}),
                param_space=space,
                tune_config=tune.TuneConfig(
                    # One worker process per CPU for the whole sweep: a trial of a few seconds
                    # would otherwise spend as long importing torch and MuJoCo again.
                    reuse_actors=True,
                    trial_name_creator=lambda trial: trial.config["trial"]["name"],
                    trial_dirname_creator=lambda trial: trial.config["trial"]["name"],
                ),
                run_config=tune.RunConfig(
                    name="tune", storage_path=str(out), verbose=0, callbacks=[Rows()],
                    failure_config=tune.FailureConfig(max_failures=0),
                ),
            )  # fmt: skip
            tuner.fit()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        wall = time.perf_counter() - t0
        tune_log.setLevel(level)
        if ours:
            ray.shutdown()
    rows = results.rows
    files = [out / RESULTS_CSV]
    if rows:
        files.append(write_summary(out, plan_, rows))
        files.append(plot_moves(out, plan_, rows))
    unfinished = {t.name for t in plan_.trials} - {r["trial"] for r in rows}
    interrupted = interrupted or bool(unfinished)
    return SweepResult(out, rows, failed, len(done), ray_start, wall, interrupted, files)


__all__ = [
    "SweepPlan",
    "SweepResult",
    "Trial",
    "parse_grid",
    "parse_seeds",
    "plan",
    "run_sweep",
]
