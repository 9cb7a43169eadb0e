"""Offline data generation (the paper's Algorithm 1) for any environment of the registry.

One pass of simulation records, per step, the state, the sub-optimal agent's action, the reward
and the environment's unworded hindsight and foresight. Every language setting is then realised
from the same trajectories (only the language differs), embedded once per distinct sentence, and
written in the core dataset format.

    trajectories = collect("toy", "rq1", seeds=range(100), workers=2)
    paths = write_language_datasets(trajectories, "toy", ["none", "pool_hf"], out_dir, encoder)
"""
from __future__ import annotations

import dataclasses
import hashlib
import multiprocessing as mp
import os
import pickle
import sys
import uuid
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from envs import augment
from envs.base import Feedback
from envs.pools import SETTINGS, Pool, load_pool, realise
from envs.registry import get_spec
from envs.voice import default_eval_voice_path, pool_sentences
from ltdt_jax.data import Dataset, tile_image_stats, vector_state_stats, write_dataset


@dataclasses.dataclass
class Trajectory:
    seed: int
    task: str
    states: np.ndarray  # [T, *S]
    actions: np.ndarray  # [T, A]
    rewards: np.ndarray  # [T]
    hindsight: list[Feedback | None]  # [T]: comment on the previous action, arriving with s_t
    foresight: list[Feedback | None]  # [T]: guidance for a_t
    expert_actions: list[Any]
    obs_texts: list[str] | None
    expert_length: int | None
    perturbed_steps: int
    success: bool

    @property
    def length(self) -> int:
        return len(self.rewards)


def _as_action_row(action) -> np.ndarray:
    return np.atleast_1d(np.asarray(action)).reshape(-1)


def rollout(env, behaviour, seed: int, max_steps: int, observation_text: bool = False) -> Trajectory:
    """One episode of the behaviour policy from ``env.reset(seed=seed)``."""
    rng = np.random.default_rng([seed, 7919])  # the behaviour's noise stream, separate from the env's
    obs, info = env.reset(seed=seed)
    behaviour.reset(rng)
    task, expert_length = info["task"], info.get("expert_length")
    states, actions, rewards, hind, fore, experts, texts = [], [], [], [], [], [], []
    perturbed, success = 0, False
    for _ in range(max_steps):
        action = behaviour.act(env, info, rng)
        perturbed += bool(behaviour.perturbed)
        states.append(np.asarray(obs))
        actions.append(_as_action_row(action))
        hind.append(info.get("hindsight"))
        fore.append(info.get("foresight"))
        experts.append(info.get("expert_action"))
        if observation_text:
            texts.append(str(info.get("observation_text", "")))
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(float(reward))
        success = success or bool(info.get("success", False))
        if terminated or truncated:
            break
    return Trajectory(
        seed=int(seed), task=task, states=np.stack(states), actions=np.stack(actions),
        rewards=np.asarray(rewards, np.float32), hindsight=hind, foresight=fore, expert_actions=experts,
        obs_texts=texts if observation_text else None, expert_length=expert_length,
        perturbed_steps=perturbed, success=success,
    )


# One environment per worker process, built on first use.
_WORKER: dict[str, Any] = {}


_ROLLOUT_MAGIC = b"ltdt-rollout-1\n"  # then the SHA-256 of the pickle, then the pickle


def read_cached_rollout(path: Path) -> Trajectory | None:
    """A cached trajectory; None when there is none or when the file is damaged (said on stderr,
    naming the file), so that the seed is rolled out again (rollouts are deterministic)."""
    if not path.is_file():
        return None
    data = path.read_bytes()
    head, digest, payload = data[:len(_ROLLOUT_MAGIC)], data[len(_ROLLOUT_MAGIC):len(_ROLLOUT_MAGIC) + 32], \
        data[len(_ROLLOUT_MAGIC) + 32:]
    if head == _ROLLOUT_MAGIC and hashlib.sha256(payload).digest() == digest:
        try:
            traj = pickle.loads(payload)
            if isinstance(traj, Trajectory):
                return traj
        except Exception:  # noqa: BLE001 - a checksummed pickle that fails to load is damaged too
            pass
    print(f"rollout cache file {path} is damaged (or from an older version); rolling its seed out again",
          file=sys.stderr, flush=True)
    return None


def write_cached_rollout(path: Path, traj: Trajectory) -> None:
    """Atomically: a killed worker never leaves a half-written file."""
    payload = pickle.dumps(traj)
    tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex[:6]}.tmp")
    tmp.write_bytes(_ROLLOUT_MAGIC + hashlib.sha256(payload).digest() + payload)
    os.replace(tmp, path)


def _worker_rollout(job: tuple) -> Trajectory:
    env_name, env_kwargs, behaviour_kwargs, seed, max_steps, cache_dir = job
    if cache_dir is not None:
        cached = read_cached_rollout(Path(cache_dir) / f"{seed}.pkl")
        if cached is not None:
            return cached
    key = repr((env_name, sorted(env_kwargs.items()), sorted(behaviour_kwargs.items())))
    if _WORKER.get("key") != key:
        spec = get_spec(env_name)
        _WORKER.update(key=key, spec=spec, env=spec.make_env(**env_kwargs),
                       behaviour=spec.make_behaviour(**behaviour_kwargs))
    traj = rollout(_WORKER["env"], _WORKER["behaviour"], seed, max_steps, _WORKER["spec"].observation_text)
    if cache_dir is not None:
        write_cached_rollout(Path(cache_dir) / f"{seed}.pkl", traj)
    return traj


def collect(
    env_name: str,
    task_set: str,
    seeds: Iterable[int],
    *,
    behaviour_kwargs: Mapping[str, Any] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    max_steps: int | None = None,
    workers: int = 1,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
) -> list[Trajectory]:
    """Roll out the sub-optimal agent once per seed, in ``workers`` processes.

    With ``cache_dir`` every finished trajectory is stored there, and a later call with the same
    directory skips it: an interrupted generation continues where it stopped.
    """
    spec = get_spec(env_name)
    if task_set not in spec.tasks:
        raise ValueError(f"{env_name} has no task set {task_set!r}; known: {sorted(spec.tasks)}")
    kwargs = dict(spec.tasks[task_set].env_kwargs, **(env_kwargs or {}))
    max_steps = max_steps or spec.max_episode_steps
    if cache_dir is not None:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
    jobs = [(env_name, kwargs, dict(behaviour_kwargs or {}), int(s), max_steps,
             None if cache_dir is None else str(cache_dir)) for s in seeds]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(jobs), desc=f"collect {env_name}/{task_set}", unit="traj", dynamic_ncols=True)
    out = []
    if workers <= 1:
        for job in jobs:
            out.append(_worker_rollout(job))
            if bar is not None:
                bar.update(1)
    else:
        # spawn, not fork: the parent may hold JAX's threads, which fork would copy half-alive.
        with mp.get_context("spawn").Pool(workers) as procs:
            for traj in procs.imap(_worker_rollout, jobs, chunksize=max(1, len(jobs) // (workers * 8))):
                out.append(traj)
                if bar is not None:
                    bar.update(1)
    if bar is not None:
        bar.close()
    return out


SILENCE = ("", "")  # a step's (hindsight, foresight) texts when nothing is said


def language_rng(seed: int, trajectory_seed: int, setting: str) -> np.random.Generator:
    """Paraphrase sampling stream of one trajectory under one setting: reproducible, independent."""
    return np.random.default_rng([seed, trajectory_seed, SETTINGS.index(setting), 104729])


def silenced_steps(seed: int, trajectory_seed: int, length: int, p: float) -> np.ndarray:
    """Which steps of a trajectory lose their feedback under ``train_silence=p``: [length] bool.

    The stream depends on neither the setting nor the pool, so every language setting is silenced
    at the same steps."""
    if p <= 0:
        return np.zeros(length, bool)
    return np.random.default_rng([seed, trajectory_seed, 15485863]).random(length) < p


def drop_parts(parts: list[tuple[str, str]], seed: int, trajectory_seed: int, p: float):
    """``part_drop=p``: a step that says both parts keeps only its hindsight with probability p/2
    and only its foresight with probability p/2 (the official MetaWorld data: 70% both, 15% H
    only, 15% F only, p = 0.3). The stream depends on neither the setting nor the pool, so every
    H+F setting drops the same part at the same steps. Returns the parts and the steps dropped."""
    if p <= 0:
        return parts, 0
    draws = np.random.default_rng([seed, trajectory_seed, 32452843]).random(len(parts))
    out = [((h, "") if u < p / 2 else ("", f)) if h and f and u < p else (h, f) for (h, f), u in zip(parts, draws)]
    return out, sum(a != b for a, b in zip(out, parts))


def voice_rng(seed: int, trajectory_seed: int, setting: str) -> np.random.Generator:
    """The stream of the new-voice options (mixed parts, word noise) of one trajectory under one
    setting: separate from ``language_rng``, so the options leave the paraphrase draws alone."""
    return np.random.default_rng([seed, trajectory_seed, SETTINGS.index(setting), 3_000_017])


def styles_pool(pool: Pool, env_name: str) -> tuple[Pool, int]:
    """``envs.augment.styled_pool`` of ``pool``, its restylings decontaminated against the
    environment's evaluation pool in a different voice (when it ships one)."""
    voice = default_eval_voice_path(get_spec(env_name).pool_path)
    avoid = pool_sentences(load_pool(voice)) if voice.is_file() else []
    return augment.styled_pool(pool, avoid)


def build_dataset(
    trajectories: Sequence[Trajectory],
    env_name: str,
    setting: str,
    encoder,
    *,
    pool: Pool | None = None,
    seed: int = 0,
    combine: str = "join",
    atlas: np.ndarray | None = None,
    extra_meta: Mapping[str, Any] | None = None,
    train_silence: float = 0.0,
    part_drop: float = 0.0,
    word_noise: float = 0.0,
    mix_parts: bool = False,
    pool_styles: bool = False,
) -> Dataset:
    """Realise one language setting for the trajectories and pack them as a ``Dataset``.

    Sentences come from the pool's train split only. ``combine`` is ``join`` (H and F as one
    sentence, the default) or ``mean`` (the average of the two embeddings, the official
    Messenger code's way). ``train_silence``: each step's feedback is replaced by silence with
    this probability (``silenced_steps``; 0, the default, is the paper's Algorithm 1, feedback at
    every step), so that an agent meets in training the silence an online teacher keeps.
    ``part_drop``: a step with both parts keeps only one of them with this probability
    (``drop_parts``; 0, the default, is the paper's; the official MetaWorld data drop 0.3).

    Options for generalising to a new voice (``envs.augment``; none changes the no-language
    setting, and all are seeded by ``seed``): ``pool_styles`` samples the pool settings from a
    train part extended by rule-made restylings (``styles_pool``); ``mix_parts`` words a step
    with both parts in a drawn order and join; ``word_noise`` drops, swaps or misspells each
    word with this probability. Applied in that order, before ``train_silence``.
    """
    spec = get_spec(env_name)
    pool = pool or load_pool(spec.pool_path)
    if not trajectories:
        raise ValueError("no trajectories to build a dataset from")
    if not 0.0 <= train_silence <= 1.0:
        raise ValueError(f"train_silence={train_silence!r} must be a probability in [0, 1]")
    if not 0.0 <= part_drop <= 1.0:
        raise ValueError(f"part_drop={part_drop!r} must be a probability in [0, 1]")
    if not 0.0 <= word_noise <= 1.0:
        raise ValueError(f"word_noise={word_noise!r} must be a probability in [0, 1]")
    if mix_parts and combine != "join":
        raise ValueError("mix_parts words both parts as one text; it needs combine='join' (a mean of two "
                         "embeddings has no order or join)")
    styles_left_out = None
    if pool_styles:
        pool, styles_left_out = styles_pool(pool, env_name)
    N, T = len(trajectories), max(t.length for t in trajectories)
    first = trajectories[0]
    states = np.zeros((N, T, *first.states.shape[1:]), first.states.dtype)
    actions = np.zeros((N, T, first.actions.shape[1]), np.int32 if spec.action_heads else np.float32)
    rewards = np.zeros((N, T), np.float32)
    valid = np.zeros((N, T), bool)
    step_parts: list[tuple[str, str]] = []
    obs_texts: list[str] = []
    silenced = dropped = mixed = noised = words = 0
    for i, traj in enumerate(trajectories):
        L = traj.length
        states[i, :L], actions[i, :L], rewards[i, :L], valid[i, :L] = traj.states, traj.actions, traj.rewards, True
        rng = language_rng(seed, traj.seed, setting)
        parts = [realise(pool, h, f, setting, rng, split="train") for h, f in zip(traj.hindsight, traj.foresight)]
        parts, n = drop_parts(parts, seed, traj.seed, part_drop)
        dropped += n
        if mix_parts or word_noise > 0:
            parts, counts = _new_voice(parts, voice_rng(seed, traj.seed, setting), mix_parts, word_noise)
            mixed, noised, words = mixed + counts[0], noised + counts[1], words + counts[2]
        silent = silenced_steps(seed, traj.seed, L, train_silence)
        step_parts.extend(SILENCE if quiet else p for p, quiet in zip(parts, silent))
        silenced += int(silent.sum())
        if traj.obs_texts is not None:
            obs_texts.extend(traj.obs_texts)

    # Each distinct sentence is embedded and stored once; steps refer to it by id. Silence is
    # always row 0 (``meta["silence_id"]``), for ModelConfig.pad_language="silence".
    unique_parts = list(dict.fromkeys([SILENCE, *step_parts]))
    texts_for_obs = list(dict.fromkeys(obs_texts))
    lang_table = encoder.encode_parts(unique_parts, combine=combine)
    sentences = [" ".join(p for p in parts if p) for parts in unique_parts]
    if texts_for_obs:
        lang_table = np.concatenate([lang_table, encoder.encode(texts_for_obs)])
        sentences += texts_for_obs
    part_id = {parts: i for i, parts in enumerate(unique_parts)}
    obs_id = {text: len(unique_parts) + i for i, text in enumerate(texts_for_obs)}
    flat_ids = np.array([part_id[p] for p in step_parts], np.int32)
    lang_ids = np.zeros((N, T), np.int32)
    lang_ids[valid] = flat_ids  # valid rows are prefixes, so row-major order matches step_parts
    obs_text_ids = None
    if obs_texts:
        obs_text_ids = np.zeros((N, T), np.int32)
        obs_text_ids[valid] = np.array([obs_id[t] for t in obs_texts], np.int32)

    tasks = list(dict.fromkeys(t.task for t in trajectories))
    task_ids = np.array([tasks.index(t.task) for t in trajectories], np.int32)
    task_table = encoder.encode(tasks)
    mean, std = vector_state_stats(states, valid)
    image_mean = image_std = None
    if atlas is not None:  # tile-id views: also the statistics of the images they render to
        image_mean, image_std = tile_image_stats(states, valid, atlas)
    meta = {
        "env": env_name,
        "language_setting": setting,
        "combine": combine,
        "embedding_model": encoder.model_id,
        "empty_embedding": encoder.empty,
        "pool": pool.path,
        "pool_split": "train",
        "language_seed": seed,
        "silence_id": 0,
        "train_silence": float(train_silence),
        "silenced_step_fraction": float(silenced / valid.sum()),
        "part_drop": float(part_drop),
        "dropped_part_fraction": float(dropped / valid.sum()),
        "word_noise": float(word_noise),
        "noised_word_fraction": float(noised / words) if words else 0.0,
        "mix_parts": bool(mix_parts),
        "mixed_step_fraction": float(mixed / valid.sum()),
        "pool_styles": bool(pool_styles),
        "pool_styles_left_out": styles_left_out,
        "trajectory_seeds": [t.seed for t in trajectories],
        "expert_lengths": [t.expert_length for t in trajectories],
        "success_rate": float(np.mean([t.success for t in trajectories])),
        "perturbation_rate": float(sum(t.perturbed_steps for t in trajectories) / valid.sum()),
        **(extra_meta or {}),
    }
    return Dataset(states=states, actions=actions, rewards=rewards, valid=valid, task_ids=task_ids,
                   task_table=task_table, lang_ids=lang_ids, lang_table=lang_table, state_mean=mean,
                   state_std=std, sentences=sentences, tasks=tasks, meta=meta, obs_text_ids=obs_text_ids,
                   image_mean=image_mean, image_std=image_std)


def _new_voice(parts: list[tuple[str, str]], rng: np.random.Generator, mix: bool, noise: float):
    """``mix_parts`` then ``add_word_noise`` on each step's (hindsight, foresight) texts;
    returns the texts and (steps mixed, words changed, words seen)."""
    out, mixed, noised, words = [], 0, 0, 0
    for h, f in parts:
        if mix and h and f:
            h, f = augment.mix_parts(h, f, rng)
            mixed += 1
        if noise > 0:
            texts = []
            for text in (h, f):
                words += len(text.split())
                text, changed = augment.add_word_noise(text, noise, rng)
                noised += changed
                texts.append(text)
            h, f = texts
        out.append((h, f))
    return out, (mixed, noised, words)


def write_language_datasets(
    trajectories: Sequence[Trajectory],
    env_name: str,
    settings: Sequence[str],
    out_dir: str | os.PathLike,
    encoder,
    **kwargs,
) -> dict[str, Path]:
    """``build_dataset`` + ``write_dataset`` for each setting, into ``out_dir/<setting>``."""
    out = {}
    for setting in settings:
        dataset = build_dataset(trajectories, env_name, setting, encoder, **kwargs)
        out[setting] = write_dataset(dataset, Path(out_dir) / setting, overwrite=True)
    return out
