"""Minari datasets read back as our ``Dataset``, each episode checked first.

    dataset = from_minari("ltdt/toy-pool_hf-v0", encoder)   # a ``Dataset``, text embedded again

A dataset exported by ``ltdt_jax.minari_export`` (whose docstring gives the layout) is checked
against the SHA-256 of every episode written at export: an episode that does not match is refused,
naming the file and the command that writes it again. A Minari dataset made elsewhere (no
checksums) is checked against its spaces and for non-finite values instead.

``from_minari`` embeds every text through the encoder (and its on-disk sentence cache), so a
round trip with the same encoder gives the same embedding at every step. Datasets are read from
``$MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``); nothing is downloaded. ``minari`` is
imported only inside the functions that use it: it is an optional dependency (the ``[minari]`` extra).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

import envs
from ltdt_jax.data import Dataset, DatasetError, tile_image_stats, vector_state_stats
from ltdt_jax.minari_export import CHECKSUM_KEY, META_KEY, OBS_TEXT_FIELD, TEXT_FIELDS, episode_checksum, episode_texts

# Per-trajectory lists of the dataset's meta, cut with the episodes when only some are read.
_PER_TRAJECTORY_META = ("trajectory_seeds", "expert_lengths")
_WHOLE_SET_META = ("success_rate", "perturbation_rate")  # no longer true of a subset: dropped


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
    source = _load(dataset_id)
    meta = minari_meta(source)
    if "env" not in meta:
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
    try:
        episodes = list(source.iterate_episodes(range(n)))
    except Exception as err:  # h5py and minari raise many kinds on a damaged file
        raise DatasetError(_damaged(dataset_id, source, f"its episodes cannot be read ({type(err).__name__}: {err})"))
    check_episodes(dataset_id, source, episodes)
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


def _load(dataset_id: str):
    """``minari.load_dataset``; a dataset whose files cannot be read raises ``DatasetError``
    (one that is not there still raises minari's ``FileNotFoundError``)."""
    import minari  # optional: the [minari] extra
    from minari.storage import get_dataset_path

    if not get_dataset_path(dataset_id).exists():
        return minari.load_dataset(dataset_id)  # minari's own message: not found, and where it looked
    try:
        return minari.load_dataset(dataset_id)
    except Exception as err:  # a damaged metadata.json or hdf5 file raises many kinds
        raise DatasetError(
            f"Minari dataset {dataset_id} in {get_dataset_path(dataset_id)} cannot be read ({type(err).__name__}: "
            f"{' '.join(str(err).split())}): it is damaged; export it again with --overwrite") from None


def _damaged(dataset_id: str, source, what: str) -> str:
    fix = ("export it again (python -m ltdt_jax.minari_io export DATASET_DIR --minari "
           f"{dataset_id} --overwrite)" if CHECKSUM_KEY in source.storage.metadata
           else "fix or replace the dataset where it came from")
    return f"Minari dataset {dataset_id} in {_data_file(source)}: {what}; the file is damaged: {fix}"


def check_episodes(dataset_id: str, source, episodes) -> None:
    """Refuse episodes that are not what was exported: against the checksums written at export,
    or for a dataset made elsewhere (no checksums), against its spaces and for non-finite values."""
    raw = source.storage.metadata.get(CHECKSUM_KEY)
    checksums = json.loads(raw) if raw else None
    state_space, action_space = source.observation_space["state"], source.action_space
    for episode in episodes:
        i, obs = episode.id, episode.observations
        state = np.asarray(obs["state"])
        if checksums is not None:
            if i >= len(checksums) or checksums[i] != episode_checksum(
                    state, episode.actions, episode.rewards, episode.terminations, episode.truncations,
                    episode_texts(obs)):
                raise DatasetError(_damaged(dataset_id, source,
                                            f"episode {i} does not match the checksum written at export"))
            continue
        problem = None
        if np.issubdtype(state.dtype, np.floating) and not np.isfinite(state).all():
            problem = "non-finite states"
        elif isinstance(state_space, gymnasium.spaces.Box) and not (
                (state >= state_space.low).all() and (state <= state_space.high).all()):
            problem = f"states outside the observation space {state_space}"
        elif not np.isfinite(np.asarray(episode.rewards, np.float64)).all():
            problem = "non-finite rewards"
        elif not _actions_in(action_space, np.asarray(episode.actions)):
            problem = f"actions outside the action space {action_space}"
        if problem:
            raise DatasetError(_damaged(dataset_id, source, f"episode {i} holds {problem}"))


def _actions_in(space, actions: np.ndarray) -> bool:
    if isinstance(space, gymnasium.spaces.Discrete):
        return bool(np.issubdtype(actions.dtype, np.integer) and ((actions >= space.start)
                                                                  & (actions < space.start + space.n)).all())
    if isinstance(space, gymnasium.spaces.MultiDiscrete):
        return bool(np.issubdtype(actions.dtype, np.integer) and actions.shape[1:] == space.shape
                    and ((actions >= space.start) & (actions < space.start + space.nvec)).all())
    return all(space.contains(a) for a in actions)


def describe(dataset_id: str) -> dict[str, Any]:
    """What a Minari dataset holds, without reading its episodes: its id, episode count, and the
    environment, task set, language setting and training silence it was exported with."""
    source = _load(dataset_id)
    meta = minari_meta(source)
    return {"id": dataset_id, "episodes": source.total_episodes, "env": meta.get("env"),
            "task_set": meta.get("task_set"), "language_setting": meta.get("language_setting"),
            "train_silence": float(meta.get("train_silence", 0.0)), "data_file": _data_file(source)}


def _data_file(source) -> Path:
    return Path(source.storage.data_path) / "main_data.hdf5"


__all__ = ["from_minari", "minari_meta", "describe", "check_episodes"]
