"""Many environments of one kind stepped together, for the evaluator (no JAX here).

Three ways, one interface (``reset(seeds)``, ``step(indices, actions)``, ``close()``), each giving
exactly what ``env.reset`` / ``env.step`` of one environment gives, info dicts included:

- ``SequentialEnvs``: the environments one after another in this process;
- ``MessengerVector``: Messenger's batched NumPy stepper (``MessengerBatch``), with feedback;
- ``WorkerEnvs``: blocks of environments in worker processes started with ``spawn`` (never
  ``fork``: the parent has JAX's threads running).

Why not gymnasium's ``AsyncVectorEnv``: it merges the per-environment info dicts into one dict of
arrays (None and nested values become object arrays, with ``_key`` masks), resets finished
environments itself, and needs fixed observation spaces (ALFWorld's are text); the teachers read
each environment's own info dict, and finished episodes must stay finished.
"""
from __future__ import annotations

import multiprocessing
import os
import traceback
import weakref
from typing import Any, Mapping, Sequence

import numpy as np

from envs.base import EnvSpec
from envs.registry import get_spec

Step = tuple[Any, float, bool, bool, dict]  # (obs, reward, terminated, truncated, info)


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class SequentialEnvs:
    """The environments one after another in this process."""

    def __init__(self, spec: EnvSpec | str, num_envs: int, env_kwargs: Mapping[str, Any] | None = None):
        spec = get_spec(spec) if isinstance(spec, str) else spec
        self.envs = [spec.make_env(**dict(env_kwargs or {})) for _ in range(num_envs)]

    def reset(self, seeds: Sequence[int]) -> list[tuple[Any, dict]]:
        return [env.reset(seed=int(seed)) for env, seed in zip(self.envs, seeds)]

    def step(self, indices: Sequence[int], actions: Sequence[Any]) -> list[Step]:
        """Step environment ``indices[i]`` with ``actions[i]``; the others are left as they are."""
        return [self.envs[b].step(a) for b, a in zip(indices, actions)]

    def close(self) -> None:
        for env in self.envs:
            if hasattr(env, "close"):
                env.close()


class MessengerVector:
    """Messenger's games in one ``MessengerBatch``: the dynamics step as one NumPy call; the A*
    expert and the feedback still run per game. Gives what ``MessengerEnv`` gives, game by game
    (NPC randomness is a hash of the episode seed and tick, so batching changes nothing)."""

    def __init__(self, num_envs: int, env_kwargs: Mapping[str, Any] | None = None):
        from envs.messenger.env import MessengerBatch

        kwargs = dict(env_kwargs or {})
        kwargs.pop("render_mode", None)
        # MessengerEnv's defaults: per-step summaries (LLM teacher) and the expert length at reset.
        self.games = MessengerBatch(num_envs, feedback=True, summary=kwargs.pop("summary", True),
                                    expert_length=kwargs.pop("expert_length", True), **kwargs)

    def reset(self, seeds: Sequence[int]) -> list[tuple[Any, dict]]:
        obs, infos = self.games.reset([int(s) for s in seeds])
        return list(zip(obs, infos))

    def step(self, indices: Sequence[int], actions: Sequence[Any]) -> list[Step]:
        games = self.games
        indices = list(indices)
        wanted = np.zeros(games.num_envs, bool)
        wanted[indices] = True
        if np.any(wanted & games.ended):
            raise ValueError("a finished Messenger game cannot be stepped again in the evaluator")
        # Games not asked for must not move: only the ended ones stay frozen in the batch.
        if np.any(~wanted & ~games.ended):
            raise ValueError("MessengerVector steps every running game at once; pass all of them")
        full = np.full(games.num_envs, 4, np.int64)  # 4 = stay, for the ended games (frozen anyway)
        for b, a in zip(indices, actions):
            if not isinstance(a, (int, np.integer)) or not 0 <= int(a) < 5:
                raise ValueError(f"action {a!r} is not in Discrete(5): use 0 up, 1 down, 2 left, 3 right, 4 stay")
            full[b] = int(a)
        obs, rewards, terminated, truncated, infos = games.step(full)
        return [(obs[b], float(rewards[b]), bool(terminated[b]), bool(truncated[b]), infos[b]) for b in indices]

    def close(self) -> None:
        pass


def _worker(conn, spec: EnvSpec, num_envs: int, env_kwargs: Mapping[str, Any]) -> None:
    """A worker process: its block of environments, driven by (command, payload) messages."""
    try:
        envs = SequentialEnvs(spec, num_envs, env_kwargs)
        conn.send(("ok", None))
    except BaseException:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        command, payload = conn.recv()
        try:
            if command == "reset":
                result = envs.reset(payload)
            elif command == "step":
                result = envs.step(*payload)
            elif command == "close":
                envs.close()
                conn.send(("ok", None))
                return
            else:
                raise ValueError(f"unknown command {command!r}")
            conn.send(("ok", result))
        except BaseException:  # noqa: BLE001
            conn.send(("error", traceback.format_exc()))


class WorkerError(RuntimeError):
    """An environment raised in a worker process (the message holds its traceback)."""


class WorkerEnvs:
    """``num_envs`` environments split into contiguous blocks over ``workers`` spawned processes.
    Each step sends every worker its environments' actions first and then collects the results,
    so the blocks step at the same time."""

    def __init__(self, spec: EnvSpec | str, num_envs: int, env_kwargs: Mapping[str, Any] | None = None,
                 workers: int | None = None):
        spec = get_spec(spec) if isinstance(spec, str) else spec  # sent to the workers by pickle
        workers = max(1, min(workers or default_workers(), num_envs))
        bounds = np.linspace(0, num_envs, workers + 1).round().astype(int)
        self.blocks = [range(lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:])]
        context = multiprocessing.get_context("spawn")
        self.conns, self.processes = [], []
        for block in self.blocks:
            parent, child = context.Pipe()
            process = context.Process(target=_worker, args=(child, spec, len(block), dict(env_kwargs or {})),
                                      daemon=True)
            process.start()
            child.close()
            self.conns.append(parent)
            self.processes.append(process)
        # Workers end with this object even when the caller never reaches close() (an exception).
        self._finalizer = weakref.finalize(self, _shut_down, self.conns, self.processes)
        try:
            for conn in self.conns:
                self._receive(conn)
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _receive(conn):
        status, payload = conn.recv()
        if status != "ok":
            raise WorkerError(f"an environment worker failed:\n{payload}")
        return payload

    def _each(self, messages: Sequence[tuple[str, Any] | None]) -> list:
        for conn, message in zip(self.conns, messages):
            if message is not None:
                conn.send(message)
        return [None if m is None else self._receive(c) for c, m in zip(self.conns, messages)]

    def reset(self, seeds: Sequence[int]) -> list[tuple[Any, dict]]:
        seeds = [int(s) for s in seeds]
        parts = self._each([("reset", seeds[block.start:block.stop]) for block in self.blocks])
        return [r for part in parts for r in part]

    def step(self, indices: Sequence[int], actions: Sequence[Any]) -> list[Step]:
        asked = [([], []) for _ in self.blocks]
        starts = [block.start for block in self.blocks]
        for b, a in zip(indices, actions):
            w = int(np.searchsorted(starts, b, side="right")) - 1
            asked[w][0].append(b - starts[w])
            asked[w][1].append(a)
        parts = self._each([("step", pair) if pair[0] else None for pair in asked])
        results = {}
        for w, (local, _) in enumerate(asked):
            for i, step in zip(local, parts[w] or []):
                results[self.blocks[w].start + i] = step
        return [results[b] for b in indices]

    def close(self) -> None:
        self._finalizer()


def _shut_down(conns, processes) -> None:
    for conn in conns:
        try:
            conn.send(("close", None))
            conn.recv()
        except (OSError, EOFError):
            pass
    for process in processes:
        process.join(timeout=10)
        if process.is_alive():
            process.terminate()


# Environments that step in microseconds, where sending a step to a worker costs more than it.
IN_PROCESS = {"toy"}


def make_vector_env(spec: EnvSpec | str, num_envs: int, env_kwargs: Mapping[str, Any] | None = None,
                    workers: int | None = None):
    """Messenger's batched stepper for Messenger; else worker processes when more than one worker
    (default: one per core, except for ``IN_PROCESS``) and more than one environment, else the
    environments in turn in this process. ``spec``: an ``EnvSpec`` or an environment's name."""
    spec = get_spec(spec) if isinstance(spec, str) else spec
    if spec.name == "messenger" and spec.make_env is messenger_make_env():
        return MessengerVector(num_envs, env_kwargs)
    if workers is None:
        workers = 1 if spec.name in IN_PROCESS else default_workers()
    if workers > 1 and num_envs > 1:
        return WorkerEnvs(spec, num_envs, env_kwargs, workers)
    return SequentialEnvs(spec, num_envs, env_kwargs)


def messenger_make_env():
    from envs.messenger.env import make_env

    return make_env
