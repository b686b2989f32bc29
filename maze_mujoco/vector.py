"""N grid envs stepped together for training: random starts, worker processes, clean transitions.

The trainer collects from a Gymnasium vector env of the grid envs. One env runs in the
trainer's process (``SyncVectorEnv``); two or more run in worker processes
(``AsyncVectorEnv``), each simulating its move while the learner takes its gradient steps.

- **Autoreset**: ``SAME_STEP``. A worker resets its env in the step that ends the episode and
  returns the true last observation in ``info["final_obs"]``; :func:`transitions` puts that, not
  the new episode's first observation, in the transition. No step is spent on a reset (as
  ``NEXT_STEP`` would, with an ignored action), and no transition crosses an episode boundary.
- **Random starts**: an autoreset passes no options, so :class:`RandomStart` picks the start
  cell itself, from its own generator seeded by ``reset(seed=...)``: each env draws its own.
- **Workers**: started with ``fork`` on Linux: two are up in about 0.1 s, against 0.5 s for
  ``forkserver``/``spawn``, which re-import the main module (torch too, under ``train.py``) and
  need an ``if __name__ == "__main__"`` guard in the calling script. Forked workers inherit
  the parent's GL state and hang if they render after the parent made an EGL context; training
  workers never render (no ``render_mode``), and the trainer probes GL in a child process
  (``video.check_gl``) and builds its envs before anything renders, so ``fork`` is safe here;
  pass ``context="forkserver"`` for envs that render. Elsewhere the platform's default start
  method is used. Workers ignore Ctrl-C: the trainer catches it, saves, and closes them.
"""

from __future__ import annotations

import functools
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv

import maze_mujoco  # noqa: F401  (registers the envs, also in a worker that unpickles a factory)
from maze_mujoco.layout import Cell, Layout

WORKER_CONTEXT = "fork" if sys.platform.startswith("linux") else None
"""Start method of the workers: the fastest, and safe for workers that never render."""

StepResult = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]


class RandomStart(gym.Wrapper):
    """Start every episode on a random free cell, unless ``reset`` names ``start_cell``.

    The cells come from the wrapper's own generator, seeded by ``reset(seed=...)`` (a child of
    that seed, so it does not repeat the env's reset-noise draws); an autoreset, which passes
    neither seed nor options, continues its stream.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.start_rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.start_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        if not options or options.get("start_cell") is None:
            cells = self.env.unwrapped.layout.free_cells
            options = {**(options or {}), "start_cell": cells[self.start_rng.integers(len(cells))]}
        return self.env.reset(seed=seed, options=options)


@dataclass(frozen=True)
class EnvFactory:
    """A picklable recipe for one grid env, called in the process that will step it."""

    env_id: str
    layout: Layout
    max_episode_steps: int
    random_start: bool = False
    in_worker: bool = False
    """Set for ``AsyncVectorEnv`` workers: they leave Ctrl-C to the trainer."""

    def __call__(self) -> gym.Env:
        if self.in_worker:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        env = gym.make(self.env_id, layout=self.layout, max_episode_steps=self.max_episode_steps)
        return RandomStart(env) if self.random_start else env


def make_vector_env(
    env_id: str,
    layout: Layout,
    max_episode_steps: int,
    n: int,
    random_start: bool = False,
    context: str | None = None,
) -> VectorEnv:
    """``n`` grid envs with ``SAME_STEP`` autoreset: in this process for one, else in workers."""
    if n < 1:
        raise ValueError(f"--envs must be at least 1, got {n}")
    if n == 1:
        factory = EnvFactory(env_id, layout, max_episode_steps, random_start)
        return SyncVectorEnv([factory], autoreset_mode=AutoresetMode.SAME_STEP)
    factory = EnvFactory(env_id, layout, max_episode_steps, random_start, in_worker=True)
    return AsyncVectorEnv(
        [factory] * n,
        context=context or WORKER_CONTEXT,
        autoreset_mode=AutoresetMode.SAME_STEP,
    )


def step_async(envs: VectorEnv, actions: np.ndarray) -> Callable[[], StepResult]:
    """Start a step of ``envs``; returns the call that waits for its results.

    Workers simulate between the two calls, so whatever the caller does in between (the
    learner's gradient steps) overlaps the physics; an in-process env steps inside the wait.
    """
    if isinstance(envs, AsyncVectorEnv):
        envs.step_async(actions)
        return envs.step_wait
    return functools.partial(envs.step, actions)


def finish(envs: VectorEnv, wait: Callable[[], StepResult] | None) -> None:
    """Collect a step still in flight (its results are dropped), then close ``envs``."""
    if wait is not None:
        wait()
    envs.close()


@dataclass
class Transition:
    """One env's move out of a vector step, with the episode's true last observation."""

    env: int
    obs: np.ndarray
    action: int
    reward: float
    next_obs: np.ndarray
    terminated: bool
    truncated: bool
    cell: Cell
    """The cell the move ended on."""


def env_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Env ``i``'s own info out of a vector env's batched ``infos`` (keys with their masks)."""
    out = {}
    for key, value in infos.items():
        mask = infos.get(f"_{key}")
        if key.startswith("_") or (mask is not None and not mask[i]):
            continue
        out[key] = env_info(value, i) if isinstance(value, dict) else value[i]
    return out


def transitions(obs: np.ndarray, actions: np.ndarray, result: StepResult) -> list[Transition]:
    """Split one ``SAME_STEP`` vector step into per-env transitions, in env order.

    Where an episode ended, the returned observation already starts the next episode; the
    transition takes the last one from ``info["final_obs"]`` instead, so it never joins two
    episodes.
    """
    next_obs, rewards, terminated, truncated, infos = result
    out = []
    for i in range(len(actions)):
        info = env_info(infos, i)
        end = bool(terminated[i] or truncated[i])
        last = info["final_obs"] if end else next_obs[i]
        cell = (info["final_info"] if end else info)["cell"]
        out.append(
            Transition(
                env=i,
                obs=obs[i],
                action=int(actions[i]),
                reward=float(rewards[i]),
                next_obs=np.asarray(last, dtype=np.float32),
                terminated=bool(terminated[i]),
                truncated=bool(truncated[i]),
                cell=tuple(int(x) for x in cell),
            )
        )
    return out


__all__ = [
    "EnvFactory",
    "RandomStart",
    "Transition",
    "env_info",
    "finish",
    "make_vector_env",
    "step_async",
    "transitions",
]
