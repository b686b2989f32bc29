"""The trainer: a run (agent, envs, counters, folder), the training loop, its checkpoints.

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

After every learning move the trainer checks whether the greedy policy is solved: optimal from
every cell, and from S on the env itself (:class:`~maze_mujoco.evaluation.SolvedCheck`; its
moves are counted apart from training moves, ``eval_moves`` in ``metrics.json``). It stops
there, or with ``keep_going`` goes on checking, so that ``metrics.json`` says whether the
policy stayed solved, and keeps the weights of the best check so far in ``best.pt``.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from maze_mujoco.agent import DQNAgent
from maze_mujoco.checkpoint import (
    BEST_NAME,
    CHECKPOINT_NAME,
    CheckpointError,
    check_layout,
    check_network,
    check_resumable,
    save_checkpoint,
)
from maze_mujoco.config import TrainConfig, validate_config
from maze_mujoco.envs import ENV_IDS, make_env
from maze_mujoco.evaluation import RETURN_WINDOW, Check, SolvedCheck, evaluate, progress_word
from maze_mujoco.layout import Layout, load_layout
from maze_mujoco.networks import network_spec
from maze_mujoco.policy import load_error
from maze_mujoco.rollout import STOPPED
from maze_mujoco.runs import EPISODES_CSV, METRICS_JSON, EpisodeLog, write_json
from maze_mujoco.vector import Collector, EnvPool, Move, make_env_pool


@dataclass
class TrainState:
    """The trainer's counters, saved in every checkpoint next to the agent's."""

    episodes: int = 0
    eval_moves: int = 0
    faults: int = 0
    """Moves the physics truncated (divergence, a robot tipped over or stuck)."""
    solved: bool = False
    """Whether the latest check found the greedy policy solved (at the end: the final one)."""
    moves_to_solve: int | None = None
    """The move at which a check first found it solved."""
    checks_after_solved: int = 0
    """Checks since it was first solved..."""
    solved_checks_after: int = 0
    """...and how many of them found it solved still."""
    best_share: float = -1.0
    """The best check so far: its share of cells with an optimal greedy move..."""
    best_solved: bool = False
    """...whether it was solved..."""
    best_move: int | None = None
    """...and the move it was made at (its weights are in best.pt)."""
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


def start_run(cfg: TrainConfig, run_dir: Path | None = None, checkpoint: dict | None = None) -> Run:
    """Build a run from ``cfg`` (or continue ``checkpoint``); raises ``ValueError`` on bad input."""
    validate_config(cfg)
    layout = load_layout(cfg.layout)
    limit = cfg.max_episode_moves
    eval_env = make_env(cfg.env, layout, limit, cfg.obs)
    ideal_env = eval_env if cfg.env == "ideal" else make_env("ideal", layout, limit, cfg.obs)
    spec = network_spec(eval_env.observation_space, eval_env.action_space, cfg.network,
                        cfg.hidden_size)  # fmt: skip
    if checkpoint is not None:
        source = f"the checkpoint in {run_dir}"
        check_resumable(checkpoint, source)
        check_layout(checkpoint, layout.grid, source=source)
        check_network(checkpoint, spec, source=source)
    # Before the agent: workers fork from a process that has not run torch yet.
    env = make_env_pool(ENV_IDS[cfg.env], layout, cfg.max_episode_moves, cfg.envs,
                        random_start=cfg.random_start, obs=cfg.obs)  # fmt: skip
    seeds = np.random.SeedSequence(cfg.seed).generate_state(4)
    agent = DQNAgent(cfg, eval_env.observation_space, eval_env.action_space, seed=int(seeds[0]))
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
        return run
    try:
        agent.load_state_dict(checkpoint["agent"])
        trainer = checkpoint["trainer"]
        run.state = TrainState(**trainer["state"])
        run.start_rng.bit_generator.state = trainer["start_rng"]
        # The training envs are not restored: they reseed from start_rng when training restarts.
        if trainer["env_rng"].get("eval_env") is not None:
            eval_env.unwrapped.np_random.bit_generator.state = trainer["env_rng"]["eval_env"]
    except (KeyError, TypeError, RuntimeError, ValueError) as err:
        run.env.close()
        raise CheckpointError(f"the checkpoint in {run_dir}: {load_error(err)}") from None
    run.resumed = True
    return run


def checkpoint_payload(run: Run, policy_only: bool = False) -> dict[str, Any]:
    """The checkpoint of ``run``: agent, trainer counters, env RNG, config, layout, network;
    with ``policy_only``, of the agent only the network it acts with (what ``best.pt`` holds)."""
    state = run.state
    if policy_only:
        agent: dict[str, Any] = {"policy": run.agent.policy.state_dict()}
        best = {"move": state.best_move, "share": state.best_share, "solved": state.best_solved}
        trainer: dict[str, Any] = {"best": best}
    else:
        agent = run.agent.state_dict()
        trainer = {
            "state": asdict(state),
            "start_rng": run.start_rng.bit_generator.state,
            "env_rng": {"eval_env": run.eval_env.unwrapped.np_random.bit_generator.state},
        }
    return {
        "config": asdict(run.config),
        "layout": {"name": run.layout.name, "grid": list(run.layout.grid)},
        "network": dict(run.agent.spec),
        "agent": agent,
        "trainer": trainer,
    }


def save_run(run: Run) -> None:
    """Write the checkpoint of ``run`` if it has a folder."""
    if run.run_dir is not None:
        save_checkpoint(run.run_dir / CHECKPOINT_NAME, checkpoint_payload(run))


def save_best(run: Run) -> None:
    """Write the policy network as ``best.pt`` (a checkpoint that holds only the policy)."""
    if run.run_dir is not None:
        save_checkpoint(run.run_dir / BEST_NAME, checkpoint_payload(run, policy_only=True))


def run_metrics(run: Run) -> dict[str, Any]:
    """The headline numbers of ``run`` for ``metrics.json`` (without its ``eval`` block)."""
    s = run.state
    return {
        "solved": s.solved,
        "first_solved_at_move": s.moves_to_solve,
        "moves_to_solve": s.moves_to_solve,
        "solved_share_after_first": None
        if not s.checks_after_solved
        else round(s.solved_checks_after / s.checks_after_solved, 4),
        "best": {
            "move": s.best_move,
            "optimal_share": round(s.best_share, 4),
            "solved": s.best_solved,
            "file": BEST_NAME,
        },  # fmt: skip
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
        "network": dict(run.agent.spec),
    }


def _progress_bar(cfg: TrainConfig, initial: int):
    if not cfg.progress:
        return None
    from tqdm import tqdm

    return tqdm(
        total=cfg.max_moves, initial=initial, unit="move", dynamic_ncols=True, mininterval=0.25
    )


class TrainingLoop:
    """One pass of training over a run: take a move, learn from it, check, log, checkpoint."""

    def __init__(self, run: Run):
        self.run = run
        cfg, agent = run.config, run.agent
        self.log = None if run.run_dir is None else EpisodeLog(run.run_dir / EPISODES_CSV,
                                                                append=run.resumed)  # fmt: skip
        self.bar = _progress_bar(cfg, agent.moves)
        self.t0 = time.perf_counter() - run.state.wall_seconds
        encode = run.eval_env.get_wrapper_attr("observe")
        self.checker = SolvedCheck(run.layout, run.eval_env, encode)
        self.loss = math.nan
        self.done = run.state.solved and not cfg.keep_going
        run.state.stopped = "solved" if self.done else "running"
        pool = run.env
        self.collector = Collector(pool, agent.act)
        self.between_steps = self.collector.poll if pool.in_workers else None
        self.ep_return = [0.0] * pool.num_envs
        self.ep_len = [0] * pool.num_envs

    def elapsed(self) -> float:
        """Wall seconds of training so far, resumed runs included."""
        return time.perf_counter() - self.t0

    def status(self) -> str:
        """The progress bar's text: episodes, exploration, recent return, loss, progress word."""
        state = self.run.state
        recent = state.returns[-RETURN_WINDOW:]
        ret = f"{np.mean(recent):+.1f}" if recent else "n/a"
        word = progress_word(state.returns, state.solved)
        return f"ep {state.episodes} eps {self.run.agent.epsilon:.2f} ret {ret} " \
               f"loss {self.loss:.3g} | {word}"  # fmt: skip

    def learn(self, move: Move) -> None:
        """Store one move and learn from it, send its env on, check solved, log the episode."""
        run, cfg, agent, state = self.run, self.run.config, self.run.agent, self.run.state
        step_loss = agent.observe(move.obs, move.action, move.reward, move.next_obs,
                                  move.terminated, self.between_steps)  # fmt: skip
        if agent.moves < cfg.max_moves:  # the next action first: the checks below take time
            self.collector.learned(move)
        state.faults += move.fault is not None
        self.ep_return[move.env] += move.reward
        self.ep_len[move.env] += 1
        if step_loss is not None:
            self.loss = step_loss
            self.check()
        if move.outcome is not None or self.done:
            self.end_episode(move)
        if self.bar is not None:
            self.bar.update(1)
        if agent.moves % cfg.checkpoint_every == 0:
            state.wall_seconds = self.elapsed()
            save_run(run)

    def check(self) -> Check:
        """Check the greedy policy: count it, keep it if it is the best, stop if solved."""
        run, state = self.run, self.run.state
        before = self.checker.eval_moves
        check = self.checker(run.agent.q_values)
        state.eval_moves += self.checker.eval_moves - before
        if state.moves_to_solve is not None:
            state.checks_after_solved += 1
            state.solved_checks_after += check.solved
        elif check.solved:
            state.moves_to_solve = run.agent.moves
            state.wall_seconds_to_solve = self.elapsed()
        state.solved = check.solved
        if (check.solved, check.share) > (state.best_solved, state.best_share):
            state.best_solved, state.best_share = check.solved, check.share
            state.best_move = run.agent.moves
            save_best(run)
        self.done = check.solved and not run.config.keep_going
        return check

    def end_episode(self, move: Move) -> None:
        """Count the episode that ``move`` ended (or that training stopped) and log its row."""
        state, agent, i = self.run.state, self.run.agent, move.env
        state.episodes += 1
        state.returns.append(self.ep_return[i])
        del state.returns[: -2 * RETURN_WINDOW]  # all the progress words look at: memory stays flat
        if self.log is not None:
            self.log.write(
                episode=state.episodes, moves=agent.moves, length=self.ep_len[i],
                outcome=move.outcome or STOPPED, epsilon=round(agent.epsilon, 4),
                loss=round(self.loss, 5), status=progress_word(state.returns, state.solved),
                wall_seconds=round(self.elapsed(), 3), **{"return": round(self.ep_return[i], 3)},
            )  # fmt: skip
        if self.bar is not None:
            self.bar.set_postfix_str(self.status(), refresh=False)
        self.ep_return[i], self.ep_len[i] = 0.0, 0

    def __call__(self) -> None:
        """Train until solved (unless ``keep_going``), the budget, or Ctrl-C; always saves."""
        run, cfg, state = self.run, self.run.config, self.run.state
        try:
            # Random start cells come from the envs' own RandomStart wrappers, seeded here. In
            # process, a move is learned from before its env acts again; workers run at most
            # one move ahead of the learner (see the module docstring).
            self.collector.start(run.env.reset(seed=int(run.start_rng.integers(2**31))))
            while not (self.done or run.agent.moves >= cfg.max_moves):
                self.learn(self.collector.next())
            if not self.done:  # check the final weights: solved means solved at the end
                self.check()
            state.stopped = "solved" if state.solved and not cfg.keep_going else "budget"
        except KeyboardInterrupt:
            state.stopped = "interrupted"
        finally:
            state.wall_seconds = self.elapsed()
            if self.bar is not None:
                self.bar.set_postfix_str(self.status())
                self.bar.close()
            if self.log is not None:
                self.log.close()
            save_run(run)
            run.env.close()


def train_run(run: Run) -> dict[str, Any]:
    """Train ``run`` until solved (or the move budget), checkpointing; returns the metrics.

    The metrics are written to the run folder's ``metrics.json`` with their ``eval`` block
    (the greedy policy from S and from every cell), unless training was interrupted.
    """
    cfg = run.config
    torch.set_num_threads(cfg.torch_threads)
    # Adam's moments of weights that stopped getting gradients decay into subnormal floats,
    # which CPUs compute many times slower; flushing them to zero saves about a tenth of a step.
    torch.set_flush_denormal(True)
    TrainingLoop(run)()
    metrics = run_metrics(run)
    if run.state.stopped != "interrupted":
        metrics["eval"] = evaluate(run.agent.q_values, run.layout, run.eval_env, cfg.env,
                                   run.ideal_env, cfg.eval_episodes)  # fmt: skip
    if run.run_dir is not None:
        write_json(run.run_dir / METRICS_JSON, metrics)
    return metrics


def train(cfg: TrainConfig, run_dir: Path | None = None) -> tuple[DQNAgent, dict[str, Any]]:
    """Train a fresh agent with ``cfg``; returns it and the metrics (a folder only if given)."""
    run = start_run(cfg, run_dir)
    return run.agent, train_run(run)
