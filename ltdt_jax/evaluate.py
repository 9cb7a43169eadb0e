"""Batched online evaluation: S trained seeds x E episodes stepped together.

Environments are NumPy (gymnasium-style ``reset(seed)`` / ``step(action)``); the policy is one
jitted call per time step for all S x E of them, over a fixed-shape context buffer of
the last K steps (right-aligned, left-padded), so it compiles once. Finished episodes are masked,
not removed. The return-to-go starts at ``target_return / return_scale`` and drops by
``reward / return_scale`` after each step, as in the Decision Transformer.

A teacher (``ltdt_jax.teachers``) supplies each step's language; its sentences are embedded in
one batch per step through the encoder's cache. The model side (``ModelPolicy``, ``ContextBuffer``)
lives in ``ltdt_jax.policy``, which needs no environment; it is re-exported here.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

import numpy as np

from envs.registry import get_spec
from envs.vector import make_vector_env
# Re-exported: the experiments and tests import the policy from here.
from ltdt_jax.policy import ContextBuffer, ModelPolicy, _policy_fn  # noqa: F401

# Two-sided 95% Student-t quantiles for small numbers of runs (df = n - 1); 1.96 beyond.
_T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262,
        10: 2.228, 12: 2.179, 15: 2.131, 20: 2.086, 25: 2.060, 30: 2.042}


def t95(df: int) -> float:
    if df <= 0:
        return float("nan")
    keys = [k for k in sorted(_T95) if k <= df]
    return _T95[keys[-1]] if df <= 30 else 1.96


def summarise(values: Sequence[float]) -> dict[str, float]:
    """Mean, sample standard deviation and the 95% confidence half-width of the mean."""
    x = np.asarray(values, np.float64)
    n = len(x)
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    return {"mean": float(x.mean()) if n else float("nan"), "std": std,
            "ci95": t95(n - 1) * std / math.sqrt(n) if n > 1 else float("nan"), "n": n}


class ExpertPolicy:
    """Replays the environment's expert action (for checking the evaluator and the envs)."""

    def __init__(self, num_agents: int = 1):
        self.num_agents = num_agents

    def __call__(self, context, infos: Sequence[Mapping]) -> np.ndarray:
        # A finished episode has no expert action; its row (zeros of a live row's shape) is ignored.
        rows = [None if i["expert_action"] is None else np.atleast_1d(np.asarray(i["expert_action"])) for i in infos]
        shape = next((r.shape for r in rows if r is not None), (1,))
        return np.stack([np.zeros(shape, np.int64) if r is None else r for r in rows])


def env_action(spec, action_row: np.ndarray):
    """What ``env.step`` takes, from one row [A] of the policy's output (as the evaluator does)."""
    return action_row if len(action_row) > 1 or not spec.action_heads else int(action_row[0])


@dataclasses.dataclass
class EvalReport:
    episodes: list[dict]  # one row per (agent, episode)
    per_agent: list[dict]  # per agent: mean return / success / length / path-weighted return
    overall: dict  # per metric: mean, std, ci95 over agents
    teacher_stats: dict


METRICS = ("return", "success", "length", "path_weighted_return")


def evaluate(
    env_name: str,
    policy,
    episode_seeds: Sequence[int],
    encoder,
    *,
    teacher=None,
    env_kwargs: Mapping[str, Any] | None = None,
    target_return: float,
    return_scale: float,
    context_len: int,
    max_steps: int | None = None,
    combine: str = "join",
    teacher_seed: int = 0,
    progress: bool = True,
    max_envs: int | None = None,
    workers: int | None = None,
) -> EvalReport:
    """Run every agent of ``policy`` on every episode seed; the environments step together.

    Agent s's episode e runs in slot b = s * E + e. ``max_envs`` bounds how many environments
    exist at once (500 MetaWorld simulators take about 12 GB): the episodes then run in chunks,
    each with every agent, and the teacher's random stream of a slot is the same whatever the
    chunking, so the results do not depend on ``max_envs``. Messenger steps through its batched
    stepper; the others in ``workers`` processes (default: one per core; 1: one after another in
    this process; ``envs/vector.py``), with the same results either way.
    """
    spec = get_spec(env_name)
    S, E = policy.num_agents, len(episode_seeds)
    max_steps = max_steps or spec.max_episode_steps
    per_chunk = E if max_envs is None else max(1, min(E, int(max_envs) // S))
    if teacher is not None and per_chunk == E:
        teacher.reset(S * E, teacher_seed)
    rows: dict[int, dict] = {}
    for first in range(0, E, per_chunk):
        chunk = range(first, min(E, first + per_chunk))
        slots = [s * E + e for s in range(S) for e in chunk]
        if teacher is not None and per_chunk < E:
            teacher.reset(len(slots), teacher_seed, slots=slots)
        label = f"evaluate {env_name} ({S}x{E})" + (f" episodes {chunk.start}-{chunk.stop - 1}" if per_chunk < E else "")
        done = _run_slots(spec, policy, [int(episode_seeds[e]) for e in chunk], encoder, teacher, env_kwargs,
                          target_return, return_scale, context_len, max_steps, combine, progress, label, workers)
        rows.update(zip(slots, done))
    episodes = [{"agent": b // E, **rows[b]} for b in range(S * E)]
    per_agent = []
    for s in range(S):
        mine = episodes[s * E:(s + 1) * E]
        # An episode whose expert length is unknown has no path-weighted return; it is left out.
        per_agent.append({"agent": s, **{m: float(np.nanmean([r[m] for r in mine])) if any(
            np.isfinite(r[m]) for r in mine) else float("nan") for m in METRICS}})
    overall = {m: summarise([a[m] for a in per_agent]) for m in METRICS}
    teacher_stats = dict(getattr(teacher, "stats", {}) or {})
    return EvalReport(episodes, per_agent, overall, teacher_stats)


def _run_slots(spec, policy, chunk_seeds: Sequence[int], encoder, teacher, env_kwargs, target_return: float,
               return_scale: float, context_len: int, max_steps: int, combine: str, progress: bool,
               label: str, workers: int | None = None) -> list[dict]:
    """Every agent on each of ``chunk_seeds`` (slot b = s * E_chunk + e): one row per slot."""
    S, E, K = policy.num_agents, len(chunk_seeds), context_len
    B = S * E
    envs = make_vector_env(spec, B, env_kwargs, workers)
    seeds = [int(chunk_seeds[b % E]) for b in range(B)]
    resets = envs.reset(seeds)
    obs = [o for o, _ in resets]
    infos = [i for _, i in resets]
    expert_lengths = [i.get("expert_length") for i in infos]
    # A task configuration groups episodes for the difficulty analysis: the environment's own
    # label where it gives one, else the task description.
    configurations = [str(i.get("configuration", i["task"])) for i in infos]

    D = encoder.dim
    buffer = ContextBuffer.for_spec(spec, B, K, obs[0], D)
    action_dtype = buffer.arrays["actions"].dtype
    task = encoder.encode([i["task"] for i in infos])  # [B, D]

    active = np.ones(B, bool)
    lang = _language(teacher, encoder, infos, None, active, combine)
    rtg = np.full(B, target_return / return_scale, np.float32)
    returns = np.zeros(B)
    lengths = np.zeros(B, np.int32)
    success = np.zeros(B, bool)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_steps, desc=label, unit="step", dynamic_ncols=True)
    for t in range(max_steps):
        obs_text = (encoder.encode([str(i.get("observation_text", "")) for i in infos])
                    if spec.observation_text else None)
        buffer.push(np.stack([np.asarray(o) for o in obs]), rtg, lang, t, obs_text)
        actions = np.asarray(policy(buffer.context(task, S), infos)).reshape(B, -1).astype(action_dtype)
        stepping = np.flatnonzero(active)
        steps = envs.step(stepping.tolist(), [env_action(spec, actions[b]) for b in stepping])
        for b, (obs[b], reward, terminated, truncated, infos[b]) in zip(stepping, steps):
            if "executed_action" in infos[b]:
                # The environment overrode the action (MetaWorld's disturbances): the context and
                # the teacher see what happened, as the training data records the behaviour's action.
                actions[b] = np.asarray(infos[b]["executed_action"]).reshape(-1)
            returns[b] += reward
            rtg[b] -= reward / return_scale
            lengths[b] += 1
            success[b] |= bool(infos[b].get("success", False))
            if terminated or truncated:
                active[b] = False
        buffer.record_actions(actions)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(active=int(active.sum()))
        if not active.any():
            break
        lang = _language(teacher, encoder, infos, actions, active, combine)
    if bar is not None:
        bar.close()
    envs.close()

    episodes = []
    for b in range(B):
        L_star = expert_lengths[b]
        pw = returns[b] * L_star / max(lengths[b], L_star) if L_star else float("nan")
        episodes.append({"episode_seed": seeds[b], "configuration": configurations[b],
                         "return": float(returns[b]),
                         "success": float(success[b]), "length": int(lengths[b]),
                         "expert_length": L_star, "path_weighted_return": float(pw)})
    return episodes


def _language(teacher, encoder, infos, last_actions, active, combine) -> np.ndarray:
    if teacher is None:
        parts = [("", "")] * len(infos)
    else:
        parts = teacher(infos, last_actions, active)
    return encoder.encode_parts(parts, combine=combine)
