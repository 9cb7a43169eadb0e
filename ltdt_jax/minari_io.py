"""Generated datasets as Minari datasets (the ``minari`` package, hdf5 storage), and back.

A Minari episode of ``L`` steps holds ``L + 1`` observations, ``L`` actions, rewards,
terminations and truncations. Ours are

    observations  {"state": the environment's state,
                   "task": the task description,
                   "feedback": the step's feedback sentence ("" where the step has none),
                   "observation_text": the text observation (ALFWorld only)}
    actions       the environment's action (``Discrete`` for one head, else ``MultiDiscrete``)

so a step's text travels as text, not as our embeddings. The generated datasets keep no state
after the last action, so the final observation repeats the last state, with empty feedback. An
episode ends in a termination when its last reward is non-zero (success in every environment,
and a Messenger death), else in a truncation. The dataset's own metadata (language setting,
task set, generator, seeds) is kept under the Minari metadata key ``ltdt_meta``, and the
environment is recorded as its gymnasium id with the task set's keyword arguments, so
``recover_environment()`` makes it (``import envs`` first, to register the ids).

    python -m ltdt_jax.data export runs/rq1-toy-smoke/data/<key>/pool_hf --minari ltdt/toy-pool_hf-v0
    dataset = from_minari("ltdt/toy-pool_hf-v0", encoder)   # a ``Dataset``, text embedded again

``from_minari`` embeds every text through the encoder (and its on-disk sentence cache), so a
round trip with the same encoder gives the same embedding at every step. Datasets are read from
and written to ``$MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``); nothing is downloaded.
"""
from __future__ import annotations

import json
import os
import shutil
import string
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ltdt_jax.data import (Dataset, DatasetError, json_default, load_dataset, tile_image_stats,
                           vector_state_stats)

META_KEY = "ltdt_meta"
TEXT_FIELDS = ("task", "feedback")
OBS_TEXT_FIELD = "observation_text"
# Per-trajectory lists of the dataset's meta, cut with the episodes when only some are read.
_PER_TRAJECTORY_META = ("trajectory_seeds", "expert_lengths")
_WHOLE_SET_META = ("success_rate", "perturbation_rate")  # no longer true of a subset: dropped


def _gym_id(env_name: str) -> str:
    import envs

    for env_id, name in envs.ENV_OF_GYM_ID.items():
        if name == env_name:
            return env_id
    raise DatasetError(f"environment {env_name!r} has no gymnasium id; known: {sorted(set(envs.ENV_OF_GYM_ID.values()))}")


def _text_space(texts: Sequence[str]):
    import gymnasium

    charset = set(string.printable).union(*map(set, texts)) if texts else set(string.printable)
    longest = max((len(t) for t in texts), default=0)
    return gymnasium.spaces.Text(max(1024, longest), min_length=0, charset="".join(sorted(charset)))


def _env_spec_and_spaces(meta: dict):
    """The registered env with the dataset's task-set keyword arguments: its EnvSpec, the state
    space and the action space (making the environment once, as Minari would)."""
    import gymnasium

    import envs  # noqa: F401  (registers the ids)
    from envs.registry import get_spec

    env_name = meta["env"]
    kwargs = {}
    task_set = meta.get("task_set")
    spec = get_spec(env_name)
    if task_set in spec.tasks:
        kwargs.update(spec.tasks[task_set].env_kwargs)
    kwargs.update((meta.get("generator") or {}).get("env_kwargs") or {})
    env = gymnasium.make(_gym_id(env_name), **kwargs)
    try:
        state_space = env.observation_space
        if isinstance(state_space, gymnasium.spaces.Dict):  # ALFWorld's id observes {state, text}
            state_space = state_space["state"]
        return env.spec, state_space, env.action_space
    finally:
        env.close()


def to_minari(dataset_path: str | os.PathLike, dataset_id: str, *, author: str | None = None,
              author_email: str | None = None, code_permalink: str | None = None,
              description: str | None = None, overwrite: bool = False):
    """Write the dataset directory ``dataset_path`` as the Minari dataset ``dataset_id``.

    Returns the ``minari.MinariDataset``. A dataset whose H+F embeddings are the mean of two
    sentences (``combine="mean"``) is refused: its text does not determine its embeddings.
    """
    import gymnasium
    import minari
    from minari.data_collector import EpisodeBuffer

    dataset = load_dataset(dataset_path)
    meta = dict(dataset.meta)
    if meta.get("combine", "join") != "join":
        raise DatasetError(
            f"{dataset_path}: its H+F embeddings are the mean of two sentences (combine={meta['combine']!r}), "
            "which the joined text it keeps cannot reproduce; export a dataset made with combine='join'"
        )
    env_spec, state_space, action_space = _env_spec_and_spaces(meta)
    discrete = isinstance(action_space, gymnasium.spaces.Discrete)
    obs_text = dataset.obs_text_ids is not None
    tasks = [dataset.tasks[i] for i in dataset.task_ids]
    episodes = []
    for i, length in enumerate(dataset.lengths):
        L = int(length)
        feedback = [dataset.sentences[j] for j in dataset.lang_ids[i, :L]] + [""]
        observations = {
            "state": np.concatenate([dataset.states[i, :L], dataset.states[i, L - 1:L]]),
            "task": [tasks[i]] * (L + 1),
            "feedback": feedback,
        }
        if obs_text:
            texts = [dataset.sentences[j] for j in dataset.obs_text_ids[i, :L]]
            observations[OBS_TEXT_FIELD] = texts + texts[-1:]
        actions = dataset.actions[i, :L]
        rewards = dataset.rewards[i, :L]
        terminated = bool(rewards[-1] != 0)
        seeds = meta.get("trajectory_seeds")
        episodes.append(EpisodeBuffer(
            id=i, seed=None if seeds is None else int(seeds[i]), observations=observations,
            actions=(actions[:, 0] if discrete else actions).astype(np.int64),
            rewards=rewards.astype(np.float64), terminations=[False] * (L - 1) + [terminated],
            truncations=[False] * (L - 1) + [not terminated],
        ))
    spaces = {"state": state_space,
              **{f: _text_space(sorted({t for e in episodes for t in e.observations[f]})) for f in TEXT_FIELDS}}
    if obs_text:
        spaces[OBS_TEXT_FIELD] = _text_space(sorted({t for e in episodes for t in e.observations[OBS_TEXT_FIELD]}))
    observation_space = gymnasium.spaces.Dict(spaces)

    from minari.storage import get_dataset_path

    where = get_dataset_path(dataset_id)
    if where.exists():
        if not overwrite:
            raise FileExistsError(f"a Minari dataset {dataset_id} already exists in {where}; pass overwrite=True "
                                  "(--overwrite) to replace it")
        shutil.rmtree(where)
    try:
        out = minari.create_dataset_from_buffers(
            dataset_id, episodes, env=env_spec, eval_env=env_spec, observation_space=observation_space,
            action_space=action_space, algorithm_name="ltdt_jax.generate: perturbed expert (Algorithm 1)",
            author=author, author_email=author_email, code_permalink=code_permalink,
            description=description or (
                f"{meta['env']} trajectories of the perturbed expert, task set {meta.get('task_set')!r}, "
                f"language {meta.get('language_setting')!r}: each observation holds the state, the task "
                "description and the step's feedback sentence"),
            data_format="hdf5", jpeg_encoding=False,
        )
        out.storage.update_metadata({META_KEY: json.dumps(meta, default=json_default)})
    except BaseException:
        shutil.rmtree(where, ignore_errors=True)  # leave no half-written dataset behind
        raise
    return out


def minari_meta(dataset) -> dict:
    """The ``ltdt_meta`` a dataset was exported with ({} for a Minari dataset made elsewhere)."""
    raw = dataset.storage.metadata.get(META_KEY)
    return json.loads(raw) if raw else {}


def from_minari(dataset_id: str, encoder, num: int | None = None, atlas: np.ndarray | None = None) -> Dataset:
    """The first ``num`` episodes (all by default) of a Minari dataset as a ``Dataset``.

    Observations must be a ``Dict`` with ``state``, ``task`` and ``feedback`` (and, for a model
    that reads text observations, ``observation_text``); every text is embedded by ``encoder``.
    ``atlas`` (HomeGrid's sprite atlas) adds the rendered images' statistics, as generation does.
    """
    import minari

    source = minari.load_dataset(dataset_id)
    meta = minari_meta(source)
    if "env" not in meta:
        import envs

        env_spec = source.env_spec
        env_name = envs.ENV_OF_GYM_ID.get(env_spec.id) if env_spec is not None else None
        if env_name is None:
            raise DatasetError(f"Minari dataset {dataset_id}: neither {META_KEY!r} metadata nor an ltdt/ gymnasium "
                               f"env spec ({None if env_spec is None else env_spec.id}), so its environment is unknown")
        meta = {"env": env_name, "language_setting": "minari"}
    space = source.observation_space
    missing = [k for k in ("state", *TEXT_FIELDS) if not hasattr(space, "spaces") or k not in space.spaces]
    if missing:
        raise DatasetError(f"Minari dataset {dataset_id}: observations must be a Dict with state, task and "
                           f"feedback; missing {missing}")
    total = source.total_episodes
    n = total if num is None else min(int(num), total)
    if n < 1:
        raise DatasetError(f"Minari dataset {dataset_id} has no episodes")
    episodes = list(source.iterate_episodes(range(n)))
    lengths = [len(e) for e in episodes]
    N, T = n, max(lengths)
    first = np.asarray(episodes[0].observations["state"])
    states = np.zeros((N, T, *first.shape[1:]), first.dtype)
    heads = np.asarray(episodes[0].actions).reshape(lengths[0], -1).shape[1]
    actions = np.zeros((N, T, heads), np.int32)
    rewards = np.zeros((N, T), np.float32)
    valid = np.arange(T)[None] < np.asarray(lengths)[:, None]
    feedback, obs_texts, tasks = [], [], []
    has_obs_text = OBS_TEXT_FIELD in space.spaces
    for i, (episode, L) in enumerate(zip(episodes, lengths)):
        obs = episode.observations
        states[i, :L] = np.asarray(obs["state"])[:L]
        actions[i, :L] = np.asarray(episode.actions).reshape(L, heads)
        rewards[i, :L] = episode.rewards
        feedback += [str(t) for t in obs["feedback"][:L]]
        tasks.append(str(obs["task"][0]))
        if has_obs_text:
            obs_texts += [str(t) for t in obs[OBS_TEXT_FIELD][:L]]

    # As generation lays it out: silence ("") in row 0, each distinct feedback sentence once,
    # then each distinct text observation, in order of first appearance; steps refer to them by id.
    sentences = list(dict.fromkeys(["", *feedback]))
    texts_for_obs = list(dict.fromkeys(obs_texts))
    lang_table = encoder.encode(sentences)
    if texts_for_obs:
        lang_table = np.concatenate([lang_table, encoder.encode(texts_for_obs)])
    sentence_id = {s: i for i, s in enumerate(sentences)}
    lang_ids = np.zeros((N, T), np.int32)
    lang_ids[valid] = [sentence_id[s] for s in feedback]  # valid rows are prefixes: row-major order
    obs_text_ids = None
    if texts_for_obs:
        obs_id = {t: len(sentences) + i for i, t in enumerate(texts_for_obs)}
        obs_text_ids = np.zeros((N, T), np.int32)
        obs_text_ids[valid] = [obs_id[t] for t in obs_texts]
    task_names = list(dict.fromkeys(tasks))
    task_ids = np.array([task_names.index(t) for t in tasks], np.int32)
    mean, std = vector_state_stats(states, valid)
    image_mean = image_std = None
    if atlas is not None:
        image_mean, image_std = tile_image_stats(states, valid, atlas)

    meta = dict(meta)
    for key in _PER_TRAJECTORY_META:
        if isinstance(meta.get(key), list):
            meta[key] = meta[key][:n]
    if n < total:
        for key in _WHOLE_SET_META:
            meta.pop(key, None)
    meta.update(embedding_model=encoder.model_id, empty_embedding=encoder.empty, silence_id=0,
                source={"minari": dataset_id, "episodes": n, "of": total})
    out = Dataset(states=states, actions=actions, rewards=rewards, valid=valid, task_ids=task_ids,
                  task_table=encoder.encode(task_names), lang_ids=lang_ids, lang_table=lang_table,
                  state_mean=mean, state_std=std, sentences=sentences + texts_for_obs, tasks=task_names,
                  meta=meta, obs_text_ids=obs_text_ids, image_mean=image_mean, image_std=image_std)
    out.validate(f"Minari dataset {dataset_id}")
    return out


def describe(dataset_id: str) -> dict[str, Any]:
    """What a Minari dataset holds, without reading its episodes: its id, episode count, and the
    environment, task set, language setting and training silence it was exported with."""
    import minari

    source = minari.load_dataset(dataset_id)
    meta = minari_meta(source)
    return {"id": dataset_id, "episodes": source.total_episodes, "env": meta.get("env"),
            "task_set": meta.get("task_set"), "language_setting": meta.get("language_setting"),
            "train_silence": float(meta.get("train_silence", 0.0)), "data_file": _data_file(source)}


def _data_file(source) -> Path:
    return Path(source.storage.data_path) / "main_data.hdf5"


__all__ = ["META_KEY", "to_minari", "from_minari", "minari_meta", "describe"]
