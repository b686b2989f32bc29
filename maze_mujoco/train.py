"""Train the DQN on a treasure maze: config and presets, the loop, evaluation, run folders.

Solved means optimal: the greedy episode from the start reaches the treasure in the BFS-optimal
number of moves, on the env being trained on. Checking that on the physical env costs physical
moves, so after every learning move the trainer first predicts the greedy path on the pure grid
model (``Layout.move``, one batched forward pass over the free cells, no physics) and runs the
real greedy episode only when that prediction is optimal and the greedy policy differs from the
last one that failed. Those evaluation moves are counted apart from training moves
(``eval_moves`` in ``metrics.json``).

The final ``eval`` block measures the greedy policy from the start on the trained env, and from
every free cell on the ideal grid env (each block names its env): on the physical env, a bad
policy from every cell could cost thousands of physical moves for a number the grid answers.

Moves come from ``--envs`` envs (:mod:`maze_mujoco.vector`), stored one by one with
``DQNAgent.observe``: each move brings its gradient steps and counts towards the target sync,
whichever env made it. One env steps in this process, and each move is learned from before
the env gets its next action, as in the tutorial. N envs step in worker processes, each on its
own clock, handed over by a :class:`~maze_mujoco.vector.Collector`: a finished move's env gets
its next action as soon as the learner sees the move (it looks between gradient steps), so it
simulates while the learner learns, unless it already has a move waiting to be learned; then
it pauses until that one is learned. The action comes from a network that has not yet learned
from the moves waiting. An env's next action is sent before the solved check, which costs
time but changes nothing the action depends on. With one env a seed gives the same weights on
every run; with more, the order in which moves arrive follows the workers' timing.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import inspect
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import maze_mujoco  # noqa: F401  (registers the envs)
from maze_mujoco.agent import LOSSES, AgentConfig, DQNAgent, QNetwork
from maze_mujoco.atomic import atomic_write_text
from maze_mujoco.checkpoint import (
    CHECKPOINT_NAME,
    CheckpointError,
    check_layout,
    check_network,
    checkpoint_path,
    load_checkpoint,
    save_checkpoint,
)
from maze_mujoco.cli import ArgumentParser, add_config_arguments
from maze_mujoco.layout import Cell, Layout, load_layout, text_map
from maze_mujoco.vector import Collector, EnvPool, Move, WorkerDied, make_env_pool

ENV_IDS = {
    "physical": "maze_mujoco/TreasureMazeGrid-v0",
    "ideal": "maze_mujoco/TreasureMazeIdeal-v0",
}
OBS_DIM, N_ACTIONS = 2, 4
RETURN_WINDOW = 20
"""Episodes in the recent-return average shown in the progress bar and its status word."""

QFunction = Callable[[np.ndarray], np.ndarray]
"""Maps normalised observations, ``(2,)`` or ``(n, 2)``, to Q-values, ``(4,)`` or ``(n, 4)``."""


@dataclass
class TrainConfig(AgentConfig):
    """Train the DQN to cross a treasure maze; writes a run folder (see --out).

    Presets: --preset default (the fields' defaults below) is tuned for the physical sim, where
    a move costs milliseconds of physics and a gradient step a fraction of one; --preset seed
    is the tutorial's hyperparameters exactly (one gradient step per move from 1,000 stored
    moves, sync every 500 moves, epsilon 1.0 -> 0.1 by 0.995 per gradient step, no Double DQN).
    Flags given on the command line override the preset.
    """

    preset: str = field(default="default", metadata={"choices": ("default", "seed")})
    """Hyperparameter preset: default (tuned for the physical sim) or seed (the tutorial's)."""
    env: str = field(default="physical", metadata={"choices": tuple(ENV_IDS)})
    """Env to train on: physical (MuJoCo robot behind grid moves) or ideal (the pure grid)."""
    layout: str = "seed"
    """Maze: a layout name, a text map or the path of a text file."""
    seed: int = 0
    """Seed for the network weights, exploration, replay sampling and the env."""
    max_moves: int = 30_000
    """Budget of training moves."""
    max_episode_moves: int = 100
    """Moves before an episode is truncated (a time-out, bootstrapped, not terminal)."""
    keep_going: bool = False
    """Keep training to --max-moves after the maze is solved instead of stopping there."""
    random_start: bool = True
    """Start each training episode on a random free cell (evaluation always starts on S)."""
    eval_episodes: int = 3
    """Greedy episodes from the start in the final evaluation."""
    out: str | None = None
    """Run folder; default runs/<date>-<time>-seed<seed>. An existing non-empty folder is an
    error unless --overwrite or --resume."""
    overwrite: bool = False
    """Allow --out to name an existing non-empty folder, replacing its run files."""
    resume: str | None = None
    """Continue the run in this folder from its checkpoint (flags given override its config)."""
    checkpoint_every: int = 5_000
    """Moves between checkpoints (one is also written at the end and on Ctrl-C)."""
    progress: bool = True
    """Show a progress bar and print the policy map at the end."""
    video: bool = True
    """Write episode.mp4, a video of the final greedy episode on the physical robot."""
    record: bool = True
    """Write episode.rrd (Rerun recording of the final greedy episode) and training.rrd."""
    torch_threads: int = 1
    """CPU threads for torch: one is fastest for this small network, and deterministic."""
    envs: int = 1
    """Envs collecting moves: 1 runs in this process; N > 1 run in N worker processes that
    simulate while the learner trains. Every env's move counts as a move (the budget, the
    gradient steps per move and the target sync all count them)."""

    # The default preset: tuned on the ideal env (same transitions as the physical one).
    lr: float = 3e-3
    """Adam learning rate."""
    learning_starts: int = 100
    """Stored moves before the first gradient step."""
    gradient_steps: int = 4
    """Gradient steps after every move once learning has started."""
    target_sync_every: int = 50
    """Moves between copies of the online network into the target network."""
    double_dqn: bool = True
    """Double DQN: the online network picks the next action, the target network values it."""
    epsilon_decay: float = 0.995
    """Factor applied to the exploration rate after every gradient step."""
    loss: str = field(default="mse", metadata={"choices": LOSSES})
    """TD loss: mse (the tutorial's) or huber."""


PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    # The tutorial's hyperparameters are AgentConfig's defaults; it always started on S.
    "seed": {**asdict(AgentConfig()), "random_start": False},
}
"""Field overrides per preset, applied to TrainConfig's defaults."""


def preset_config(name: str, **overrides: Any) -> TrainConfig:
    """The config of preset ``name`` with ``overrides`` applied on top."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
    return dataclasses.replace(TrainConfig(), **{**PRESETS[name], **overrides, "preset": name})


def validate_config(cfg: TrainConfig) -> None:
    """Raise ``ValueError`` for settings that cannot train."""
    positive = (
        "hidden_size", "batch_size", "buffer_size", "target_sync_every", "max_moves",
        "max_episode_moves", "eval_episodes", "checkpoint_every", "torch_threads", "envs",
    )  # fmt: skip
    for name in positive:
        if getattr(cfg, name) < 1:
            flag = "--" + name.replace("_", "-")
            raise ValueError(f"{flag} must be at least 1, got {getattr(cfg, name)}")
    if cfg.gradient_steps < 0 or cfg.learning_starts < 0:
        raise ValueError("--gradient-steps and --learning-starts must not be negative")
    if not 0.0 <= cfg.epsilon_end <= cfg.epsilon_start <= 1.0:
        raise ValueError("epsilon must satisfy 0 <= --epsilon-end <= --epsilon-start <= 1")
    if not 0.0 < cfg.epsilon_decay <= 1.0:
        raise ValueError(f"--epsilon-decay must be in (0, 1], got {cfg.epsilon_decay}")
    if not 0.0 <= cfg.gamma <= 1.0:
        raise ValueError(f"--gamma must be in [0, 1], got {cfg.gamma}")
    if not 0.0 < cfg.lr < math.inf:
        raise ValueError(f"--lr must be a positive number, got {cfg.lr}")


# --- envs and greedy evaluation --------------------------------------------------------------


def make_env(kind: str, layout: Layout, max_episode_moves: int) -> gym.Env:
    """A grid env of ``kind`` (physical or ideal) on ``layout``."""
    if kind not in ENV_IDS:
        raise ValueError(f"env must be one of {', '.join(ENV_IDS)}, got {kind!r}")
    try:
        return gym.make(ENV_IDS[kind], layout=layout, max_episode_steps=max_episode_moves)
    except ModuleNotFoundError as err:
        raise ValueError(f"the {kind} env is not available ({err}); try --env ideal") from None


def greedy_policy(q_fn: QFunction, layout: Layout) -> dict[Cell, int]:
    """The greedy action on every free cell, from one batched forward pass."""
    cells = layout.free_cells
    q = q_fn(np.stack([layout.normalise(c) for c in cells]))
    return dict(zip(cells, np.argmax(q, axis=1).tolist(), strict=True))


def grid_path(layout: Layout, policy: dict[Cell, int], start: Cell, limit: int) -> list[Cell]:
    """Cells visited following ``policy`` on the pure grid model, at most ``limit`` moves."""
    path = [start]
    cell = start
    for _ in range(limit):
        if layout.is_terminal(cell):
            break
        cell = layout.move(cell, policy[cell])
        path.append(cell)
    return path


def predicts_optimal(layout: Layout, policy: dict[Cell, int]) -> bool:
    """True if ``policy`` on the grid model reaches the treasure from S in the optimal moves."""
    path = grid_path(layout, policy, layout.start, layout.optimal_moves)
    return path[-1] == layout.treasure


@dataclass
class Episode:
    """One greedy episode: its return, moves, the cells visited and whether it found treasure."""

    ret: float
    moves: int
    cells: list[Cell]
    treasure: bool


def greedy_episode(env: gym.Env, q_fn: QFunction, start: Cell | None = None) -> Episode:
    """Run the greedy policy on ``env`` from ``start`` (default S) until the episode ends."""
    obs, info = env.reset(options={"start_cell": start} if start is not None else None)
    treasure_cell = env.unwrapped.layout.treasure
    cells, ret, moves = [tuple(info["cell"])], 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(int(np.argmax(q_fn(obs))))
        ret += float(reward)
        moves += 1
        cells.append(tuple(info["cell"]))
        if terminated or truncated:
            return Episode(ret, moves, cells, bool(terminated) and cells[-1] == treasure_cell)


def is_optimal(episode: Episode, layout: Layout, start: Cell | None = None) -> bool:
    """True if ``episode`` reached the treasure in the BFS-optimal moves from its start."""
    need = layout.distances_to_treasure().get(start or layout.start)
    return episode.treasure and episode.moves == need


def evaluate(
    q_fn: QFunction,
    layout: Layout,
    env: gym.Env,
    env_name: str,
    ideal_env: gym.Env,
    episodes: int = 1,
) -> dict[str, Any]:
    """The ``eval`` block: the greedy policy from S on ``env`` and from every free cell."""
    runs = [greedy_episode(env, q_fn) for _ in range(episodes)]
    start = {
        "env": env_name,
        "episodes": episodes,
        "success_rate": float(np.mean([e.treasure for e in runs])),
        "optimal_rate": float(np.mean([is_optimal(e, layout) for e in runs])),
        "mean_return": float(np.mean([e.ret for e in runs])),
        "path_length": runs[0].moves,
        "optimal_moves": layout.optimal_moves,
        "path": [list(c) for c in runs[0].cells],
    }
    dist = layout.distances_to_treasure()
    cells = [c for c in layout.free_cells]
    per_cell = [greedy_episode(ideal_env, q_fn, c) for c in cells]
    reachable = [(c, e) for c, e in zip(cells, per_cell, strict=True) if c in dist]
    every = {
        "env": "ideal",
        "cells": len(cells),
        "success_rate": float(np.mean([e.treasure for e in per_cell])),
        "optimal_rate": float(np.mean([is_optimal(e, layout, c) for c, e in reachable])),
        "mean_return": float(np.mean([e.ret for e in per_cell])),
        "mean_path_length": float(np.mean([e.moves for e in per_cell])),
        "mean_optimal_moves": float(np.mean([dist[c] for c, _ in reachable])),
    }
    return {"start": start, "all_cells": every}


def progress_word(returns: list[float], solved: bool, window: int = RETURN_WINDOW) -> str:
    """The tutorial's words for where training stands, from the measured episode returns."""
    if solved:
        return "solved"
    recent, previous = returns[-window:], returns[-2 * window : -window]
    if len(recent) >= window // 2 and np.mean(recent) > 0:
        return "progressing well"  # most recent episodes reached the treasure
    if previous and np.mean(recent) > np.mean(previous) + 0.5:
        return "improving"
    return "still learning"


# --- the run ---------------------------------------------------------------------------------


@dataclass
class TrainState:
    """The trainer's counters, saved in every checkpoint next to the agent's."""

    episodes: int = 0
    eval_moves: int = 0
    faults: int = 0
    """Moves the physics truncated (divergence, a robot tipped over or stuck)."""
    solved: bool = False
    moves_to_solve: int | None = None
    wall_seconds: float = 0.0
    wall_seconds_to_solve: float | None = None
    stopped: str = "running"
    returns: list[float] = field(default_factory=list)
    """The last episodes' returns (two windows of RETURN_WINDOW, what the progress needs)."""


@dataclass
class Run:
    """Everything one training run holds: config, layout, agent, envs, folder and counters."""

    config: TrainConfig
    layout: Layout
    agent: DQNAgent
    env: EnvPool
    """The training envs (``--envs`` of them), reseeded from ``start_rng`` when training starts."""
    eval_env: gym.Env
    ideal_env: gym.Env
    run_dir: Path | None
    state: TrainState
    start_rng: np.random.Generator
    resumed: bool = False
    env_states: dict[str, Any] = field(default_factory=dict)


def start_run(cfg: TrainConfig, run_dir: Path | None = None, checkpoint: dict | None = None) -> Run:
    """Build a run from ``cfg`` (or continue ``checkpoint``); raises ``ValueError`` on bad input."""
    validate_config(cfg)
    layout = load_layout(cfg.layout)
    if checkpoint is not None:
        check_layout(checkpoint, layout.grid, source=f"the checkpoint in {run_dir}")
        check_network(checkpoint, OBS_DIM, N_ACTIONS, cfg.hidden_size)
    eval_env = make_env(cfg.env, layout, cfg.max_episode_moves)
    ideal_env = eval_env if cfg.env == "ideal" else make_env("ideal", layout, cfg.max_episode_moves)
    # Before the agent: workers fork from a process that has not run torch yet.
    env = make_env_pool(
        ENV_IDS[cfg.env], layout, cfg.max_episode_moves, cfg.envs, random_start=cfg.random_start
    )
    seeds = np.random.SeedSequence(cfg.seed).generate_state(4)
    agent = DQNAgent(cfg, OBS_DIM, N_ACTIONS, seed=int(seeds[0]))
    run = Run(
        config=cfg,
        layout=layout,
        agent=agent,
        env=env,
        eval_env=eval_env,
        ideal_env=ideal_env,
        run_dir=run_dir,
        state=TrainState(),
        start_rng=np.random.default_rng(int(seeds[1])),
    )
    if checkpoint is None:
        eval_env.reset(seed=int(seeds[3]))
    else:
        try:
            agent.load_state_dict(checkpoint["agent"])
        except (KeyError, RuntimeError, ValueError) as err:
            raise CheckpointError(f"the checkpoint in {run_dir}: {load_error(err)}") from None
        trainer = checkpoint["trainer"]
        run.state = TrainState(**trainer["state"])
        run.start_rng.bit_generator.state = trainer["start_rng"]
        for name, e in (("eval_env", eval_env),):  # the training envs reseed from start_rng
            if trainer["env_rng"].get(name) is not None:
                e.unwrapped.np_random.bit_generator.state = trainer["env_rng"][name]
        run.resumed = True
    return run


def checkpoint_payload(run: Run) -> dict[str, Any]:
    """The checkpoint of ``run``: agent, trainer counters, env RNG states, config and layout."""
    # The training envs are not saved: they reseed from start_rng when training (re)starts.
    env_rng = {"eval_env": run.eval_env.unwrapped.np_random.bit_generator.state}
    return {
        "config": asdict(run.config),
        "layout": {"name": run.layout.name, "grid": list(run.layout.grid)},
        "network": {
            "obs_dim": OBS_DIM,
            "n_actions": N_ACTIONS,
            "hidden_size": run.config.hidden_size,
        },
        "agent": run.agent.state_dict(),
        "trainer": {
            "state": asdict(run.state),
            "start_rng": run.start_rng.bit_generator.state,
            "env_rng": env_rng,
        },
    }


def save_run(run: Run) -> None:
    """Write the checkpoint and ``metrics.json`` (without eval) of ``run`` if it has a folder."""
    if run.run_dir is not None:
        save_checkpoint(run.run_dir / CHECKPOINT_NAME, checkpoint_payload(run))


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as indented JSON, atomically (temp file, fsync, rename)."""
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def trim_episode_log(path: Path, episodes: int) -> None:
    """Cut ``episodes.csv`` back to the header and rows ``1..episodes`` of a resumed checkpoint.

    After a crash the log may run ahead of the last checkpoint (or end in a half row); resuming
    replays those episodes, so their rows go, and the log again has one row per episode.
    """
    if not path.is_file():
        return

    def number(line: str) -> int:  # a half row (no line end) counts as past the checkpoint
        head = line.split(",", 1)[0]
        return int(head) if line.endswith("\n") and head.isdigit() else episodes + 1

    with open(path, encoding="utf-8", newline="") as f:
        lines = f.read().splitlines(keepends=True)
    keep = lines[:1] + [line for line in lines[1:] if number(line) <= episodes]
    if keep != lines:
        atomic_write_text(path, "".join(keep))


EPISODE_FIELDS = (
    "episode", "moves", "length", "return", "outcome", "epsilon", "loss", "status", "wall_seconds",
)  # fmt: skip


def check_solved(
    q_fn: QFunction, layout: Layout, eval_env: gym.Env, last_failed: list
) -> tuple[bool, int]:
    """Is the greedy policy optimal on ``eval_env``? Returns the verdict and the moves it cost.

    The real greedy episode runs only when the grid model predicts an optimal path and the
    greedy policy differs from the last one that failed there (kept in ``last_failed``).
    """
    policy = greedy_policy(q_fn, layout)
    if not predicts_optimal(layout, policy):
        return False, 0
    key = tuple(policy.values())
    if last_failed and last_failed[0] == key:
        return False, 0
    episode = greedy_episode(eval_env, q_fn)
    if is_optimal(episode, layout):
        return True, episode.moves
    last_failed[:] = [key]
    return False, episode.moves


def train_run(run: Run) -> dict[str, Any]:
    """Train until solved (or the move budget), checkpointing; returns the metrics."""
    cfg, agent, state, layout = run.config, run.agent, run.state, run.layout
    torch.set_num_threads(cfg.torch_threads)
    # Adam's moments of weights that stopped getting gradients decay into subnormal floats,
    # which CPUs compute many times slower; flushing them to zero saves about a tenth of a step.
    torch.set_flush_denormal(True)
    log = contextlib.ExitStack()
    writer = None
    if run.run_dir is not None:
        log_path = run.run_dir / "episodes.csv"
        new = not (run.resumed and log_path.exists())
        mode = "w" if new else "a"
        # Line-buffered: each episode's row is on disk before the next, so a kill loses none.
        file = open(log_path, mode, newline="", encoding="utf-8", buffering=1)  # noqa: SIM115
        writer = csv.writer(log.enter_context(file))
        if new:
            writer.writerow(EPISODE_FIELDS)
    bar = _progress_bar(cfg, agent.moves)
    t0 = time.perf_counter() - state.wall_seconds
    last_failed: list = []
    loss = math.nan
    done = state.solved and not cfg.keep_going
    state.stopped = "solved" if done else "running"

    pool = run.env
    n = pool.num_envs
    collector = Collector(pool, agent.act)
    between_steps = collector.poll if pool.in_workers else None
    ep_return, ep_len = [0.0] * n, [0] * n

    def end_episode(t: Move) -> None:
        state.episodes += 1
        state.returns.append(ep_return[t.env])
        del state.returns[: -2 * RETURN_WINDOW]  # all the progress words look at: memory stays flat
        outcome = _outcome(t, layout)
        status = progress_word(state.returns, state.solved)
        if writer is not None:
            writer.writerow(
                (state.episodes, agent.moves, ep_len[t.env], round(ep_return[t.env], 3), outcome,
                 round(agent.epsilon, 4), round(loss, 5), status,
                 round(time.perf_counter() - t0, 3))
            )  # fmt: skip
        if bar is not None:
            bar.set_postfix_str(_postfix(state, agent.epsilon, loss, status), refresh=False)
        ep_return[t.env], ep_len[t.env] = 0.0, 0

    def stop() -> bool:
        return done or agent.moves >= cfg.max_moves

    def learn(t: Move) -> None:
        """Store one move and learn from it, send its env on, check solved, log the episode."""
        nonlocal done, loss
        step_loss = agent.observe(
            t.obs, t.action, t.reward, t.next_obs, t.terminated, between_steps
        )
        if agent.moves < cfg.max_moves:  # the next action first: the checks below take time
            collector.learned(t)
        state.faults += t.fault is not None
        ep_return[t.env] += t.reward
        ep_len[t.env] += 1
        if step_loss is not None:
            loss = step_loss
            if not state.solved and _solved_now(run, last_failed):
                state.solved = True
                state.moves_to_solve = agent.moves
                state.wall_seconds_to_solve = time.perf_counter() - t0
                done = not cfg.keep_going
        if t.terminated or t.truncated or done:
            end_episode(t)
        if bar is not None:
            bar.update(1)
        if agent.moves % cfg.checkpoint_every == 0:
            state.wall_seconds = time.perf_counter() - t0
            save_run(run)

    try:
        # Random start cells come from the envs' own RandomStart wrappers, seeded here. In
        # process, a move is learned from before its env acts again; workers run at most one
        # move ahead of the learner (see the module docstring).
        collector.start(pool.reset(seed=int(run.start_rng.integers(2**31))))
        while not stop():
            learn(collector.next())
        state.stopped = "solved" if state.solved and not cfg.keep_going else "budget"
    except KeyboardInterrupt:
        state.stopped = "interrupted"
    finally:
        state.wall_seconds = time.perf_counter() - t0
        if bar is not None:
            bar.set_postfix_str(
                _postfix(state, agent.epsilon, loss, progress_word(state.returns, state.solved))
            )
            bar.close()
        log.close()
        save_run(run)
        run.env.close()
    metrics = run_metrics(run)
    if state.stopped != "interrupted":
        metrics["eval"] = evaluate(
            agent.q_values, layout, run.eval_env, cfg.env, run.ideal_env, cfg.eval_episodes
        )
    if run.run_dir is not None:
        write_json(run.run_dir / "metrics.json", metrics)
    return metrics


def _solved_now(run: Run, last_failed: list) -> bool:
    solved, cost = check_solved(run.agent.q_values, run.layout, run.eval_env, last_failed)
    run.state.eval_moves += cost
    return solved


def run_metrics(run: Run) -> dict[str, Any]:
    """The headline numbers of ``run`` for ``metrics.json``."""
    s = run.state
    return {
        "solved": s.solved,
        "moves_to_solve": s.moves_to_solve,
        "wall_seconds": round(s.wall_seconds, 3),
        "wall_seconds_to_solve": None
        if s.wall_seconds_to_solve is None
        else round(s.wall_seconds_to_solve, 3),
        "episodes": s.episodes,
        "moves": run.agent.moves,
        "train_steps": run.agent.train_steps,
        "eval_moves": s.eval_moves,
        "faults": s.faults,
        "stopped": s.stopped,
        "env": run.config.env,
        "layout": run.layout.name,
        "optimal_moves": run.layout.optimal_moves,
        "preset": run.config.preset,
        "seed": run.config.seed,
    }


def _outcome(move: Move, layout: Layout) -> str:
    """How the episode that ``move`` ended ended, for ``episodes.csv``."""
    if move.terminated:
        return "treasure" if move.cell == layout.treasure else "trap"
    if move.fault is not None:
        return "fault"  # the physics failed (divergence, tipping, stuck): see metrics "faults"
    return "timeout" if move.truncated else "stopped"


def _postfix(state: TrainState, epsilon: float, loss: float, status: str) -> str:
    recent = state.returns[-RETURN_WINDOW:]
    ret = f"{np.mean(recent):+.1f}" if recent else "n/a"
    return f"ep {state.episodes} eps {epsilon:.2f} ret {ret} loss {loss:.3g} | {status}"


def _progress_bar(cfg: TrainConfig, initial: int):
    if not cfg.progress:
        return None
    from tqdm import tqdm

    return tqdm(
        total=cfg.max_moves, initial=initial, unit="move", dynamic_ncols=True, mininterval=0.25
    )


def train(cfg: TrainConfig, run_dir: Path | None = None) -> tuple[DQNAgent, dict[str, Any]]:
    """Train a fresh agent with ``cfg``; returns it and the metrics (a folder only if given)."""
    run = start_run(cfg, run_dir)
    return run.agent, train_run(run)


def write_episode_outputs(
    run_dir: Path, policy: Policy, layout: Layout, config: TrainConfig
) -> list[Path]:
    """Write ``episode.mp4`` / ``episode.rrd`` of the final greedy episode; returns the files.

    The one place those outputs are written, gated by ``config.video`` and ``config.record``.
    Both drive the physical robot, also for runs trained on the ideal env: the point is to see
    it drive. ``training.rrd`` beside them holds the training curves from ``episodes.csv``.
    """
    files: list[Path] = []
    properties = {"config": asdict(config)}
    if config.video:
        from maze_mujoco.video import write_episode_video

        video = write_episode_video(
            layout,
            policy.action,
            run_dir / "episode.mp4",
            seed=config.seed,
            max_moves=config.max_episode_moves,
        )
        files.append(video.path)
    if config.record:
        from maze_mujoco.recording import read_episode_log, record_episodes, record_training

        stats = record_episodes(
            layout,
            policy,
            run_dir / "episode.rrd",
            seed=config.seed,
            max_moves=config.max_episode_moves,
            properties=properties,
        )
        files.append(stats.path)
        episodes = read_episode_log(run_dir / "episodes.csv")
        files.append(
            record_training(
                run_dir / "training.rrd",
                episodes,
                properties=properties,
                layout=layout,
                q_function=policy,
            )
        )
    return files


# --- policies from checkpoints ---------------------------------------------------------------


@dataclass
class Policy:
    """A trained Q-network as a function: normalised obs ``(2,)`` -> Q-values ``(4,)``."""

    network: QNetwork
    layout: Layout
    config: TrainConfig

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        return self.network(x).numpy()

    def action(self, obs: np.ndarray) -> int:
        """The greedy action for ``obs``."""
        return int(np.argmax(self(obs)))

    def arrows(self) -> dict[Cell, int]:
        """The greedy action on every free cell, for :func:`text_map`."""
        return greedy_policy(self, self.layout)


def load_error(err: Exception) -> str:
    """One line for a state dict that does not fit its network: torch's first complaint."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    detail = next((line for line in lines if "size mismatch" in line), lines[-1] if lines else "")
    return f"the network shape does not match the saved weights ({detail[:240]})"


def config_from_dict(values: dict[str, Any]) -> TrainConfig:
    """A TrainConfig from a saved dict, ignoring fields this version does not know."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    return TrainConfig(**{k: v for k, v in values.items() if k in known})


def load_policy(checkpoint: str | os.PathLike) -> Policy:
    """The greedy policy of a checkpoint file or run folder, with its layout and config."""
    data = load_checkpoint(checkpoint)
    cfg = config_from_dict(data["config"])
    layout = load_layout("\n".join(data["layout"]["grid"]))
    layout = dataclasses.replace(layout, name=data["layout"].get("name", layout.name))
    net = data["network"]
    check_network(data, OBS_DIM, N_ACTIONS, int(net.get("hidden_size", cfg.hidden_size)))
    network = QNetwork(net["obs_dim"], net["n_actions"], net["hidden_size"])
    try:
        network.load_state_dict(data["agent"]["online"])
    except (KeyError, RuntimeError) as err:
        raise CheckpointError(f"{checkpoint}: {load_error(err)}") from None
    network.eval()
    return Policy(network=network, layout=layout, config=cfg)


# --- command lines ---------------------------------------------------------------------------


def _config_parser(prog: str | None) -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog=prog,
        description=inspect.getdoc(TrainConfig),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_config_arguments(parser, TrainConfig)
    return parser


_UNSET = object()


def explicit_flags(parser: argparse.ArgumentParser, argv: list[str] | None) -> dict[str, Any]:
    """The config fields given on the command line (not left at their defaults)."""
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    parser.set_defaults(**dict.fromkeys(names, _UNSET))
    ns = parser.parse_args(argv)
    return {k: v for k, v in vars(ns).items() if v is not _UNSET}


def default_run_dir(cfg: TrainConfig, root: Path = Path("runs")) -> Path:
    """A new folder name, never an existing one: ``runs/<date>-<time>-seed<seed>[-n]``."""
    base = root / f"{datetime.now():%Y%m%d-%H%M%S}-seed{cfg.seed}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def prepare_run_dir(path: Path, overwrite: bool) -> Path:
    """Create the run folder (a non-empty one only if ``overwrite``) and check it is writable."""
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {path} exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise ValueError(
            f"run folder {path} already exists and is not empty; "
            "use --overwrite to replace it or --resume to continue it"
        )
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-test"
        probe.write_text("", encoding="utf-8")
        probe.unlink()
    except OSError as err:
        raise ValueError(f"cannot write the run folder {path}: {err.strerror or err}") from None
    return path


def check_outputs(cfg: TrainConfig) -> None:
    """Fail before any training time is spent if the final video could not be rendered."""
    if not cfg.video:
        return
    from maze_mujoco.video import check_gl

    try:
        check_gl()
    except RuntimeError as err:
        raise ValueError(f"{err} (or pass --no-video)") from None


def setup_from_argv(argv: list[str] | None, prog: str | None) -> Run:
    """Parse the command line and build the run (fresh or resumed); ``ValueError`` on bad input."""
    flags = explicit_flags(_config_parser(prog), argv)
    if flags.get("resume"):
        run_dir = Path(flags["resume"])
        data = load_checkpoint(checkpoint_path(run_dir))
        saved = config_from_dict(data["config"])
        cfg = dataclasses.replace(saved, **{**flags, "out": str(run_dir), "resume": None})
        if cfg.preset != saved.preset:
            raise ValueError("--preset cannot change on --resume")
        check_outputs(cfg)
        run = start_run(cfg, run_dir if run_dir.is_dir() else run_dir.parent, data)
        assert run.run_dir is not None
        trim_episode_log(run.run_dir / "episodes.csv", run.state.episodes)
        return run
    cfg = preset_config(flags.get("preset", "default"), **flags)
    validate_config(cfg)
    load_layout(cfg.layout)  # a bad layout fails before any folder is made
    make_env(cfg.env, load_layout(cfg.layout), cfg.max_episode_moves).close()
    check_outputs(cfg)
    run_dir = Path(cfg.out) if cfg.out else default_run_dir(cfg)
    existed = run_dir.exists()
    prepare_run_dir(run_dir, cfg.overwrite)
    cfg = dataclasses.replace(cfg, out=str(run_dir))
    try:
        run = start_run(cfg, run_dir)
        write_json(run_dir / "config.json", asdict(cfg))
    except BaseException:
        if not existed:  # leave nothing behind; rmdir only ever removes an empty folder
            with contextlib.suppress(OSError):
                (run_dir / "config.json").unlink(missing_ok=True)
                run_dir.rmdir()
        raise
    return run


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """``python train.py`` / ``maze-mujoco train``: train, write the run folder, show the policy."""
    prog = prog or "train.py"
    try:
        run = setup_from_argv(argv, prog)
    except ValueError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    assert run.run_dir is not None
    cfg = run.config
    what = "resuming" if run.resumed else "training"
    print(
        f"{what} on the {cfg.env} {run.layout.name!r} maze (optimal path "
        f"{run.layout.optimal_moves} moves), preset {cfg.preset}, seed {cfg.seed} -> {run.run_dir}"
    )
    with stop_signals() as caught:
        try:
            metrics = train_run(run)
        except KeyboardInterrupt:  # after the loop: in its last save or the final evaluation
            save_run(run)
            write_json(run.run_dir / "metrics.json", run_metrics(run))
            metrics = {"stopped": "interrupted"}
        except WorkerDied as err:  # train_run saved the run on its way out
            print(f"{prog}: error: {err}; continue with --resume {run.run_dir}", file=sys.stderr)
            return 1
        if metrics["stopped"] == "interrupted":
            print(f"interrupted: checkpoint saved; continue with --resume {run.run_dir}")
            return interrupted_exit_code(caught)
        policy = Policy(run.agent.online, run.layout, cfg)
        print(summary(metrics, run.layout, policy))
        try:
            for path in write_episode_outputs(run.run_dir, policy, run.layout, cfg):
                print(f"wrote {path}")
        except KeyboardInterrupt:
            print(f"interrupted while writing the final outputs; the run in {run.run_dir} is saved")
            return interrupted_exit_code(caught)
    return 0


@contextlib.contextmanager
def stop_signals() -> Iterator[list[int]]:
    """Treat SIGTERM like Ctrl-C while training: the trainer saves a checkpoint and stops.

    The first SIGINT or SIGTERM raises ``KeyboardInterrupt``; later ones are ignored so they
    cannot cut off the save that follows (a checkpoint is atomic, so ``kill -9`` stays safe).
    Yields the list of signals caught; the previous handlers are restored on exit.
    """
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught  # only the main thread may set handlers; leave the defaults
        return

    def handler(signum: int, frame: object) -> None:
        caught.append(signum)
        if len(caught) == 1:
            raise KeyboardInterrupt

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield caught
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def interrupted_exit_code(caught: list[int]) -> int:
    """The shell's code for death by the first signal caught: 130 (SIGINT), 143 (SIGTERM)."""
    return 128 + (caught[0] if caught else signal.SIGINT)


def summary(metrics: dict[str, Any], layout: Layout, policy: Policy) -> str:
    """A few lines for a person: solved or not, the evaluation, the policy map."""
    ev = metrics["eval"]
    start, every = ev["start"], ev["all_cells"]
    if metrics.get("solved"):
        head = f"solved in {metrics['moves_to_solve']} moves ({metrics['wall_seconds_to_solve']} s)"
    elif "solved" in metrics:
        head = f"not solved in {metrics['moves']} moves"
    else:
        head = "evaluation"
    lines = [
        head,
        f"from the start ({start['env']}): success {start['success_rate']:.0%}, return "
        f"{start['mean_return']:+.1f}, path {start['path_length']} moves "
        f"(optimal {start['optimal_moves']})",
        f"from all {every['cells']} free cells ({every['env']}): success "
        f"{every['success_rate']:.0%}, optimal {every['optimal_rate']:.0%}, return "
        f"{every['mean_return']:+.1f}",
        text_map(layout, policy=policy.arrows()),
    ]
    return "\n".join(lines)


@dataclass
class EvaluateConfig:
    """Evaluate a checkpoint's greedy policy and print it as arrows over the maze."""

    env: str | None = field(default=None, metadata={"choices": (None, *ENV_IDS)})
    """Env to evaluate on: physical or ideal (default: the env it was trained on)."""
    episodes: int = 3
    """Greedy episodes from the start."""
    json: bool = False
    """Print the evaluation as JSON instead of text."""


def evaluate_main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """``maze-mujoco evaluate CHECKPOINT``: print the evaluation and the policy map."""
    prog = prog or "maze-mujoco evaluate"
    parser = ArgumentParser(prog=prog, description=EvaluateConfig.__doc__)
    parser.add_argument("checkpoint", help="a checkpoint.pt file or a run folder holding one")
    add_config_arguments(parser, EvaluateConfig)
    ns = parser.parse_args(argv)
    try:
        policy = load_policy(ns.checkpoint)
        if ns.episodes < 1:
            raise ValueError(f"--episodes must be at least 1, got {ns.episodes}")
        env_name = ns.env or policy.config.env
        limit = policy.config.max_episode_moves
        env = make_env(env_name, policy.layout, limit)
        ideal = env if env_name == "ideal" else make_env("ideal", policy.layout, limit)
    except ValueError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    env.reset(seed=policy.config.seed)
    result = evaluate(policy, policy.layout, env, env_name, ideal, ns.episodes)
    if ns.json:
        print(json.dumps(result, indent=2))
    else:
        print(summary({"eval": result}, policy.layout, policy))
    return 0
