"""Batched online evaluation: S trained seeds x E episodes stepped together.

Environments are NumPy (gymnasium-style ``reset(seed)`` / ``step(action)``); the policy is one
jitted call per time step for all S x E of them, over a fixed-shape context buffer of
the last K steps (right-aligned, left-padded), so it compiles once. Finished episodes are masked,
not removed. The return-to-go starts at ``target_return / return_scale`` and drops by
``reward / return_scale`` after each step, as in the Decision Transformer.

A teacher (``ltdt_jax.teachers``) supplies each step's language; its sentences are embedded in
one batch per step through the encoder's cache.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from envs.registry import get_spec
from envs.vector import make_vector_env
from ltdt_jax import model as ltdt_model
from ltdt_jax.config import ModelConfig
from ltdt_jax.errors import PolicyError
from ltdt_jax.train import seeds_in_sequence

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


def _over_agents(fn):
    """jit of ``fn(params, *per_agent, stats)`` over the leading agent axis of ``params`` and of
    every per-agent argument: in sequence on CPU (see ``train.seeds_in_sequence``), else vmap."""
    if seeds_in_sequence():
        return jax.jit(lambda params, *args: jax.lax.map(lambda xs: fn(*xs, args[-1]), (params, *args[:-1])))
    return jax.jit(lambda params, *args: jax.vmap(lambda *xs: fn(*xs, args[-1]))(params, *args[:-1]))


def _last_step(model_cfg: ModelConfig, out):
    return [l[:, -1] for l in out["logits"]] if model_cfg.action_heads else out["action"][:, -1]


@functools.lru_cache(maxsize=None)
def _policy_fn(model_cfg: ModelConfig):
    """The action outputs at the last context step, for every agent; one per config, so every
    policy of the same architecture shares the compiled function."""

    def last_step(params, context, stats):
        return _last_step(model_cfg, ltdt_model.apply(params, model_cfg, context, stats, train=False))

    return _over_agents(last_step)


@functools.lru_cache(maxsize=None)
def _cached_policy_fns(model_cfg: ModelConfig):
    """(full, incremental) versions of ``_policy_fn`` that also return the state embeddings
    [E, K, H]; ``incremental`` encodes only the newest state and reuses the previous call's
    embeddings of the others, shifted by one step."""

    def full(params, context, stats):
        emb = ltdt_model.encode_states(params, model_cfg, context["states"], stats)
        return incremental_from(params, context, emb, stats)

    def incremental(params, context, previous, newest, stats):
        emb = jnp.concatenate([previous[:, 1:], ltdt_model.encode_states(params, model_cfg, newest, stats)], axis=1)
        return incremental_from(params, context, emb, stats)

    def incremental_from(params, context, emb, stats):
        rest = {k: v for k, v in context.items() if k != "states"}
        out = ltdt_model.apply(params, model_cfg, {**rest, "state_embedding": emb}, stats, train=False)
        return _last_step(model_cfg, out), emb

    return _over_agents(full), _over_agents(incremental)


class ModelPolicy:
    """The LTDT agents of S seeds: one jitted call maps contexts [S, E, K, ...] to actions.

    With an image encoder (``cnn``, ``tiles``) the policy keeps the state embeddings of its last
    call: when the new context's states are the last one's shifted by one step (the evaluator's
    sliding window), only the newest state goes through the CNN, a K-fold saving. Any other
    context is encoded in full, so callers need not know about the cache.
    """

    def __init__(self, model_cfg: ModelConfig, params: Any, stats: Mapping[str, np.ndarray]):
        self.cfg = model_cfg
        self.params = params
        self.stats = {k: jnp.asarray(v) for k, v in stats.items()}
        self.num_agents = int(jax.tree_util.tree_leaves(params)[0].shape[0])
        self._logits = _policy_fn(model_cfg)
        self.caches_states = model_cfg.state_encoder in ("cnn", "tiles")
        self._last_states, self._embeddings = None, None
        self.calls = {"full": 0, "incremental": 0}

    def logits(self, context: Mapping[str, np.ndarray]):
        if not self.caches_states:
            return self._logits(self.params, {k: jnp.asarray(v) for k, v in context.items()}, self.stats)
        states = np.array(context["states"])  # a copy: callers shift their buffers in place
        rest = {k: jnp.asarray(v) for k, v in context.items() if k != "states"}
        full, incremental = _cached_policy_fns(self.cfg)
        last = self._last_states
        if last is not None and last.shape == states.shape and np.array_equal(states[:, :, :-1], last[:, :, 1:]):
            out, self._embeddings = incremental(self.params, rest, self._embeddings, jnp.asarray(states[:, :, -1:]),
                                                self.stats)
            self.calls["incremental"] += 1
        else:
            out, self._embeddings = full(self.params, {**rest, "states": jnp.asarray(states)}, self.stats)
            self.calls["full"] += 1
        self._last_states = states
        return out

    def __call__(self, context: Mapping[str, np.ndarray], infos: Sequence[Mapping]) -> np.ndarray:
        out = self.logits(context)
        check_finite_outputs(out, self.num_agents)
        if not self.cfg.action_heads:
            return np.asarray(out).reshape(len(infos), -1)
        heads = [np.asarray(jax.nn.log_softmax(l)).reshape(len(infos), -1) for l in out]  # [B, n_h]
        actions = np.stack([h.argmax(-1) for h in heads], 1)
        for b, info in enumerate(infos):
            admissible = info.get("admissible")
            if admissible is not None and len(admissible):
                # Score every legal structured action by its heads' summed log-probabilities.
                rows = np.asarray(admissible)
                score = sum(heads[i][b, rows[:, i]] for i in range(len(heads)))
                actions[b] = rows[int(np.argmax(score))]
        return actions


def check_finite_outputs(out, num_agents: int) -> None:
    """Refuse NaN or infinite action outputs [S, E, ...] (the argmax of NaN logits is a silent 0)."""
    for leaf in jax.tree_util.tree_leaves(out):
        finite = np.isfinite(np.asarray(leaf)).reshape(num_agents, -1).all(axis=1)
        if not finite.all():
            raise PolicyError(
                f"the policy's action outputs are not finite for agent {int(np.argmin(finite))} (of {num_agents}) "
                "in its parameters or inputs: its checkpoint is damaged or training diverged; train it again"
            )


class ExpertPolicy:
    """Replays the environment's expert action (for checking the evaluator and the envs)."""

    def __init__(self, num_agents: int = 1):
        self.num_agents = num_agents

    def __call__(self, context, infos: Sequence[Mapping]) -> np.ndarray:
        # A finished episode has no expert action; its row (zeros of a live row's shape) is ignored.
        rows = [None if i["expert_action"] is None else np.atleast_1d(np.asarray(i["expert_action"])) for i in infos]
        shape = next((r.shape for r in rows if r is not None), (1,))
        return np.stack([np.zeros(shape, np.int64) if r is None else r for r in rows])


class ContextBuffer:
    """The last K steps of B episodes, right-aligned and left-padded: the evaluator's context
    window (``experiments.teach`` and ``hindsight_mistakes`` build theirs with it too). ``push``
    a step (state, return-to-go, language, timestep) before the policy call, ``record_actions``
    after it; ``context`` gives the policy's input [S, E, K, ...].

    Arrays (``self.arrays``): states [B, K, *state], actions [B, K, A], rtg [B, K],
    lang [B, K, D], timesteps [B, K], mask [B, K] (False on padding), obs_text [B, K, D] if asked.
    """

    def __init__(self, num_envs: int, context_len: int, state_example: np.ndarray, lang_dim: int,
                 num_heads: int, action_dtype=np.int32, obs_text: bool = False):
        B, K = num_envs, context_len
        state = np.asarray(state_example)
        self.arrays = {
            "states": np.zeros((B, K, *state.shape), state.dtype),
            "actions": np.zeros((B, K, num_heads), action_dtype),
            "rtg": np.zeros((B, K), np.float32),
            "lang": np.zeros((B, K, lang_dim), np.float32),
            "timesteps": np.zeros((B, K), np.int32),
            "mask": np.zeros((B, K), bool),
        }
        if obs_text:
            self.arrays["obs_text"] = np.zeros((B, K, lang_dim), np.float32)
        self.num_pushed = 0

    @classmethod
    def for_spec(cls, spec, num_envs: int, context_len: int, state_example: np.ndarray, lang_dim: int):
        # Every environment here has categorical heads; a continuous one would take A = 1.
        action_dtype = np.int32 if spec.action_heads else np.float32
        return cls(num_envs, context_len, state_example, lang_dim, len(spec.action_heads) or 1, action_dtype,
                   obs_text=spec.observation_text)

    def push(self, states: np.ndarray, rtg: np.ndarray, lang: np.ndarray, timestep: int,
             obs_text: np.ndarray | None = None) -> None:
        """Append one step for all B episodes: states [B, *state], rtg [B], lang [B, D]; the action
        slot is 0 until ``record_actions``."""
        a = self.arrays
        if self.num_pushed:
            for arr in a.values():
                arr[:, :-1] = arr[:, 1:].copy()
        a["states"][:, -1] = states
        a["rtg"][:, -1] = rtg
        a["lang"][:, -1] = lang
        a["timesteps"][:, -1] = timestep
        a["mask"][:, -1] = True
        a["actions"][:, -1] = 0
        if "obs_text" in a:
            if obs_text is None:
                raise ValueError("this environment has text observations: pass obs_text [B, D] to push()")
            a["obs_text"][:, -1] = obs_text
        self.num_pushed += 1

    def record_actions(self, actions: np.ndarray) -> None:
        """The actions [B, A] the policy chose at the newest step."""
        a = self.arrays["actions"]
        a[:, -1] = np.asarray(actions).reshape(a.shape[0], a.shape[2])

    def context(self, task: np.ndarray, num_agents: int = 1) -> dict[str, np.ndarray]:
        """The policy's input: every array as [S, E, K, ...] (B = S * E, agent-major), task [S, E, D]."""
        B = self.arrays["mask"].shape[0]
        if B % num_agents:
            raise ValueError(f"{B} episodes do not split into {num_agents} agents")
        E = B // num_agents
        out = {k: v.reshape(num_agents, E, *v.shape[1:]).copy() for k, v in self.arrays.items()}
        out["task"] = np.asarray(task, np.float32).reshape(num_agents, E, -1)
        return out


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
