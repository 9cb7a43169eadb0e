"""The model side of evaluation: the jitted policy of S trained seeds and the context window.

Kept apart from ``ltdt_jax.evaluate`` (which steps the environments, and so imports ``envs`` and
gymnasium) so that what only runs the model, such as ``benchmarks/accelerator.py`` on a machine
without the environments, imports JAX, Flax and NumPy alone. ``ltdt_jax.evaluate`` re-exports
these names, where the experiments import them from.
"""
from __future__ import annotations

import functools
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ltdt_jax import model as ltdt_model
from ltdt_jax.config import ModelConfig
from ltdt_jax.errors import PolicyError
from ltdt_jax.train_step import seeds_in_sequence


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


class ContextBuffer:
    """The last K steps of B episodes, right-aligned and left-padded: the evaluator's context
    window (``experiments.teaching_session`` and ``hindsight_mistakes`` build theirs with it too). ``push``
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
