"""Vectorised evaluation: Messenger's batched stepper and worker processes give exactly what the
environments stepped one after another give (episodes, teacher statistics, every sentence)."""
import hashlib
import re

import numpy as np
import pytest

import ltdt_jax.evaluate as evaluate_module
from envs.registry import get_spec
from envs.vector import SequentialEnvs, WorkerEnvs, WorkerError, make_vector_env
from ltdt_jax.evaluate import evaluate
from ltdt_jax.teachers import make_teacher


class FixedPolicy:
    """The same actions for the same call sequence: a seeded stream, one draw per call."""

    def __init__(self, num_agents, num_actions, seed=0):
        self.num_agents, self.num_actions, self.rng = num_agents, num_actions, np.random.default_rng(seed)

    def __call__(self, context, infos):
        return self.rng.integers(0, self.num_actions, (len(infos), 1))


class HashEncoder:
    """A stand-in sentence encoder that records every sentence it embeds."""

    dim = 8

    def __init__(self):
        self.texts = []

    def encode(self, texts):
        self.texts += list(texts)
        return np.stack([np.frombuffer(hashlib.sha256(t.encode()).digest()[:32], np.uint8)[:8].astype(np.float32)
                         for t in texts]) if texts else np.zeros((0, 8), np.float32)

    def encode_parts(self, parts, combine="join"):
        return self.encode([f"{h} | {f}" for h, f in parts])


def run(env, workers=None, steps=None, seeds=range(5), num_agents=2):
    spec = get_spec(env)
    encoder = HashEncoder()
    teacher = make_teacher("simulated-human", spec)
    report = evaluate(env, FixedPolicy(num_agents, spec.action_heads[0]), list(seeds), encoder, teacher=teacher,
                      env_kwargs=dict(spec.tasks["rq1"].env_kwargs), target_return=spec.target_return,
                      return_scale=spec.return_scale, context_len=3, max_steps=steps, progress=False, workers=workers)
    # repr: episodes without an expert length have a NaN path-weighted return, and NaN != NaN
    return repr((report.episodes, report.teacher_stats, encoder.texts))


def test_messenger_batch_equals_the_games_one_after_another(monkeypatch):
    batched = run("messenger", seeds=range(1_000_000, 1_000_012))
    monkeypatch.setattr(evaluate_module, "make_vector_env",
                        lambda spec, n, kwargs, workers: SequentialEnvs(spec, n, kwargs))
    sequential = run("messenger", seeds=range(1_000_000, 1_000_012))
    assert batched == sequential
    assert len(set(re.findall(r"'length': (\d+)", batched))) > 1  # episodes ended at different steps


def test_toy_in_workers_equals_in_process():
    assert run("toy", workers=2) == run("toy", workers=1)


def test_homegrid_in_workers_equals_in_process():
    assert run("homegrid", workers=2, steps=15, seeds=range(3)) == run("homegrid", workers=1, steps=15, seeds=range(3))


def test_default_layout():
    assert type(make_vector_env("messenger", 3)).__name__ == "MessengerVector"
    assert isinstance(make_vector_env("toy", 3), SequentialEnvs)  # steps in microseconds: no workers
    assert isinstance(make_vector_env("toy", 3, workers=1), SequentialEnvs)


def test_a_worker_error_is_raised_in_the_parent_and_workers_shut_down():
    envs = WorkerEnvs("toy", 4, workers=2)
    envs.reset(range(4))
    with pytest.raises(WorkerError, match="Traceback"):
        envs.step([0, 3], ["not an action", "nor this"])
    processes = list(envs.processes)
    envs.close()
    assert not any(p.is_alive() for p in processes)
