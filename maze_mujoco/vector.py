"""N grid envs for training, each on its own clock: random starts, worker processes, clean moves.

The trainer collects from an :class:`EnvPool` through a :class:`Collector`. One env runs in
the trainer's process; two or more run in worker processes, one env each, **not in lockstep**:
an env whose move has finished gets its next action as soon as the trainer sees the move (it
looks between gradient steps) and simulates while the learner learns. No env waits for a
slower one (a lockstep vector step waits for the slowest of its moves, and physical moves vary
from 0.1 s to 1.5 s of sim time: that caps two lockstep envs at about 1.5 times one), and an
env waits for the learner only when it is ``ahead`` moves in front of it.
The price: with two or more envs the order in which moves arrive follows the workers' timing,
so a seed gives the same weights on every run only with ``--envs 1``.

- **Episode ends**: a worker resets its env in the step that ends the episode and returns
  both the true last observation (stored in the replay buffer) and the new episode's first one
  (acted on next), so no stored move ever joins two episodes.
- **Random starts**: :class:`RandomStart` picks each episode's start cell from its own
  generator seeded by ``reset(seed=...)``: each env draws its own.
- **Workers**: started with ``fork`` on Linux (two are up in about 0.1 s, against 0.5 s for
  ``forkserver``/``spawn``, which re-import the main module and need an ``if __name__ ==
  "__main__"`` guard). Forked workers inherit the parent's GL state and hang if they render
  after the parent made an EGL context; training workers never render, and the trainer probes
  GL in a child process (``gl.check_gl``) and builds its envs before anything renders.
  Workers ignore Ctrl-C: the trainer catches it, saves, and closes them. They run at a lower
  priority than the trainer (:data:`WORKER_NICE`).

The grid envs also work in Gymnasium's own ``SyncVectorEnv`` and ``AsyncVectorEnv`` (they
pickle, and render lazily in the worker; use ``context="forkserver"`` for envs that render).
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import multiprocessing.connection
import os
import signal
import sys
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from maze_mujoco.env import FAULTS
from maze_mujoco.envs import register_envs
from maze_mujoco.layout import Cell, Layout
from maze_mujoco.rollout import step_env

WORKER_CONTEXT = "fork" if sys.platform.startswith("linux") else None
"""Start method of the workers: the fastest, and safe for workers that never render."""

CLOSE_TIMEOUT = 5.0
"""Seconds a worker gets to finish its move and exit before it is terminated."""

WORKER_NICE = 10
"""How much lower the workers' scheduling priority is than the trainer's. Every env waits for
the learner sooner or later, so when the processes outnumber the cores the learner goes first;
with a core each, nothing changes."""


class WorkerDied(RuntimeError):
    """An env's worker process ended (killed, out of memory) while the trainer needed it."""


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
    obs: str = "xy"
    """The observation kind (:mod:`maze_mujoco.observations`)."""
    in_worker: bool = False
    """Set for ``AsyncVectorEnv`` workers: they leave Ctrl-C to the trainer."""

    def __call__(self) -> gym.Env:
        if self.in_worker:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        register_envs()  # also in a worker that unpickled this factory
        env = gym.make(self.env_id, layout=self.layout, max_episode_steps=self.max_episode_steps,
                       obs=self.obs)  # fmt: skip
        return RandomStart(env) if self.random_start else env


@dataclass
class Move:
    """One env's finished move, as the replay buffer wants it, and where the env goes on from."""

    env: int
    obs: np.ndarray
    action: int
    reward: float
    next_obs: np.ndarray
    """The move's true last observation, also when the episode ended with it."""
    terminated: bool
    truncated: bool
    cell: Cell
    """The cell the move ended on."""
    following: np.ndarray
    """The observation the env's next action is picked from: ``next_obs``, or after an episode
    ended the first observation of the next one."""
    outcome: str | None = None
    """How the episode ended with this move (:data:`maze_mujoco.rollout.OUTCOMES`), if it did."""

    @property
    def fault(self) -> str | None:
        """The physics fault that truncated the episode (a name in ``FAULTS``), if one did."""
        return self.outcome if self.outcome in FAULTS else None


def step_and_continue(env: gym.Env, action: int) -> tuple:
    """Step ``env`` (:func:`~maze_mujoco.rollout.step_env`); where the episode ends, reset it.
    The fields of a :class:`Move` after env index, observation and action: ``(next_obs,
    reward, terminated, truncated, cell, following, outcome)``.
    """
    step = step_env(env, None, action)  # the observation stays with the trainer
    following = step.next_obs
    if step.outcome is not None:
        following, _ = env.reset()
    return (step.next_obs, step.reward, step.terminated, step.truncated, step.cell, following,
            step.outcome)  # fmt: skip


def _worker(pipe: mp.connection.Connection, factory: EnvFactory) -> None:
    """A worker's loop: ``("reset", seed)`` -> first obs, ``("step", action)`` -> a move."""
    with contextlib.suppress(OSError):  # where priorities cannot change, run at the trainer's
        os.nice(WORKER_NICE)
    env = factory()
    try:
        while True:
            command, data = pipe.recv()
            if command == "step":
                pipe.send(step_and_continue(env, data))
            elif command == "reset":
                pipe.send(env.reset(seed=data)[0])
            else:
                break
    except (EOFError, BrokenPipeError):
        pass  # the trainer went away
    finally:
        env.close()


class EnvPool:
    """``n`` grid envs, each stepped on its own clock: in this process for one, else in workers.

    :meth:`send` starts env ``i``'s move; :meth:`wait` blocks until at least one move has
    finished and returns every finished one, in env order; :meth:`poll` returns them without
    blocking.
    """

    def __init__(self, factory: EnvFactory, n: int, context: str | None = None):
        if n < 1:
            raise ValueError(f"--envs must be at least 1, got {n}")
        self.num_envs = n
        self._obs: list[np.ndarray | None] = [None] * n
        self._actions = [0] * n
        self._busy: set[int] = set()
        self._env: gym.Env | None = None
        self._pipes: list[mp.connection.Connection] = []
        self._procs: list = []
        if n == 1:
            self._env = factory()
            return
        ctx = mp.get_context(context or WORKER_CONTEXT)
        worker_factory = dataclasses.replace(factory, in_worker=True)
        for _ in range(n):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, worker_factory), daemon=True)
            proc.start()
            child.close()
            self._pipes.append(parent)
            self._procs.append(proc)

    @property
    def in_workers(self) -> bool:
        """True if the envs step in worker processes (concurrently with this one)."""
        return self._env is None

    @property
    def in_flight(self) -> int:
        """Moves started with :meth:`send` and not yet returned by :meth:`wait`/:meth:`poll`."""
        return len(self._busy)

    def reset(self, seed: int) -> list[np.ndarray]:
        """Reset every env, env ``i`` with seed ``seed + i``; their first observations."""
        self.drain()
        if self._env is not None:
            return [self._env.reset(seed=seed)[0]]
        for i in range(self.num_envs):
            self._send(i, ("reset", seed + i))
        return [self._recv(i) for i in range(self.num_envs)]

    def send(self, i: int, obs: np.ndarray, action: int) -> None:
        """Start env ``i``'s move ``action``, picked from its observation ``obs``."""
        self._obs[i], self._actions[i] = obs, int(action)
        self._busy.add(i)
        if self._env is None:
            self._send(i, ("step", int(action)))

    def wait(self) -> list[Move]:
        """Block until a move has finished; every finished move, in env order."""
        if not self._busy:
            return []
        if self._env is not None:
            return [self._move(0, step_and_continue(self._env, self._actions[0]))]
        mp.connection.wait([self._pipes[i] for i in self._busy])
        return self.poll()

    def poll(self) -> list[Move]:
        """Every move the workers have finished, without blocking (none for an in-process env,
        which steps in :meth:`wait`)."""
        if self._env is not None:
            return []
        ready = [i for i in sorted(self._busy) if self._pipes[i].poll()]
        return [self._move(i, self._recv(i)) for i in ready]

    def _send(self, i: int, message: tuple) -> None:
        try:
            self._pipes[i].send(message)
        except OSError:  # BrokenPipeError: the worker is gone
            raise self._died(i) from None

    def _recv(self, i: int):
        try:
            return self._pipes[i].recv()
        except (EOFError, OSError):
            raise self._died(i) from None

    def _died(self, i: int) -> WorkerDied:
        proc = self._procs[i]
        proc.join(1.0)
        code = proc.exitcode
        if code is None:
            how = "its pipe broke"
        elif code < 0:
            how = f"killed by signal {-code}"
        else:
            how = f"exit code {code}"
        return WorkerDied(f"the worker of env {i} (pid {proc.pid}) stopped mid-run ({how})")

    def _move(self, i: int, result: tuple) -> Move:
        self._busy.discard(i)
        next_obs, reward, terminated, truncated, cell, following, outcome = result
        obs, next_obs = np.asarray(self._obs[i], np.float32), np.asarray(next_obs, np.float32)
        return Move(i, obs, self._actions[i], reward, next_obs, terminated, truncated, cell,
                    following, outcome)  # fmt: skip

    def drain(self) -> None:
        """Wait for every move in flight and drop it (in process, none has started)."""
        if self._env is not None:
            self._busy.clear()
        while self._busy:
            self.wait()

    def close(self) -> None:
        """Finish the moves in flight, stop the workers (or close the in-process env)."""
        if self._env is not None:
            self._env.close()
            self._busy.clear()
            return
        try:
            self.drain()
            for pipe in self._pipes:
                pipe.send(("close", None))
        except (WorkerDied, OSError):
            pass
        for proc in self._procs:
            proc.join(CLOSE_TIMEOUT)
            if proc.is_alive():
                proc.terminate()
        for pipe in self._pipes:
            pipe.close()
        self._pipes, self._procs = [], []


class Collector:
    """Hands the pool's moves to the learner, one at a time, and keeps the envs stepping.

    An env may run ahead of the learner by ``ahead`` moves: when its move arrives it gets its
    next action at once if it has at most ``ahead`` moves waiting to be learned, else it pauses
    until the learner catches up. By default ``ahead`` is 1 with workers (an env simulates its
    next move while the learner learns its last) and 0 in process (each move is learned from
    before the env acts again, the tutorial's order). :meth:`poll`, called between gradient
    steps, takes the moves that finished meanwhile, so a worker waits only when it is ahead.
    """

    def __init__(self, pool: EnvPool, act: Callable[[np.ndarray], int], ahead: int | None = None):
        self.pool, self.act = pool, act
        self.ahead = (1 if pool.in_workers else 0) if ahead is None else ahead
        self.waiting: deque[Move] = deque()
        """Moves that arrived and are not yet learned, oldest first."""
        self.unlearned = [0] * pool.num_envs
        self._paused: dict[int, np.ndarray] = {}

    @property
    def paused(self) -> set[int]:
        """The envs waiting for the learner to catch up."""
        return set(self._paused)

    def start(self, first_obs: list[np.ndarray]) -> None:
        """Send every env its first action, from its first observation."""
        for i, obs in enumerate(first_obs):
            self.pool.send(i, obs, self.act(obs))

    def next(self) -> Move:
        """The oldest move not yet learned, waiting for one if none has arrived."""
        while not self.waiting:
            self._arrived(self.pool.wait())
        return self.waiting.popleft()

    def poll(self) -> None:
        """Take the moves that finished meanwhile (does not block)."""
        self._arrived(self.pool.poll())

    def learned(self, move: Move) -> None:
        """Mark ``move`` as learned from; its env goes on if it had paused."""
        self.unlearned[move.env] -= 1
        if move.env in self._paused and self.unlearned[move.env] <= self.ahead:
            obs = self._paused.pop(move.env)
            self.pool.send(move.env, obs, self.act(obs))

    def _arrived(self, moves: list[Move]) -> None:
        for move in moves:
            self.waiting.append(move)
            self.unlearned[move.env] += 1
            if self.unlearned[move.env] <= self.ahead:
                self.pool.send(move.env, move.following, self.act(move.following))
            else:
                self._paused[move.env] = move.following


def make_env_pool(
    env_id: str,
    layout: Layout,
    max_episode_steps: int,
    n: int,
    random_start: bool = False,
    context: str | None = None,
    obs: str = "xy",
) -> EnvPool:
    """``n`` grid envs of ``env_id`` on ``layout`` showing ``obs``, for the trainer."""
    factory = EnvFactory(env_id, layout, max_episode_steps, random_start, obs)
    return EnvPool(factory, n, context)


__all__ = [
    "Collector",
    "EnvFactory",
    "EnvPool",
    "Move",
    "RandomStart",
    "WorkerDied",
    "make_env_pool",
    "step_and_continue",
]
