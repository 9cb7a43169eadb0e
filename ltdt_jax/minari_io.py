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
task set, generator, seeds; the paraphrase pool by file name and SHA-256, no machine path) is
kept under the Minari metadata key ``ltdt_meta``, and the environment is recorded as its
gymnasium id with the task set's keyword arguments, so ``recover_environment()`` makes it
(``import envs`` first, to register the ids); ``recover_environment(eval_env=True)`` makes the
environment its agents are evaluated in (MetaWorld: with the paper's disturbances).

The export also records, where it can:
  infos         each step's ``info`` as the gymnasium ids give it (``envs.gym_api.PlainInfo``:
                the expert's action, the feedback's template keys and slots, success, ...),
                found by replaying each episode's actions from its seed (checked against the
                stored states: a replay that differs stops the export)
  ref_min_score, ref_max_score   the mean return of a uniform random policy and of the expert
                over ``reference_episodes`` evaluation episodes (seeds from 1,000,000, the
                evaluation's) in the evaluation environment, so ``minari.get_normalized_score``
                works; not measured for ALFWorld, where an episode costs seconds
  author, author_email, code_permalink   from the arguments, else ``git config user.name`` /
                ``user.email`` and the repository's commit
  ``ltdt_checksums``   the SHA-256 of every episode's arrays and texts; ``from_minari`` refuses
                an episode that does not match them. A dataset made elsewhere (no checksums) is
                checked against its spaces and for non-finite values instead.

    python -m ltdt_jax.minari_io export runs/rq1-toy-smoke/data/<key>/pool_hf --minari ltdt/toy-pool_hf-v0
    dataset = from_minari("ltdt/toy-pool_hf-v0", encoder)   # a ``Dataset``, text embedded again

``from_minari`` embeds every text through the encoder (and its on-disk sentence cache), so a
round trip with the same encoder gives the same embedding at every step. Datasets are read from
and written to ``$MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``); nothing is downloaded.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import string
import subprocess
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ltdt_jax.data import (Dataset, DatasetError, json_default, load_dataset, tile_image_stats,
                           vector_state_stats)

META_KEY = "ltdt_meta"
CHECKSUM_KEY = "ltdt_checksums"
NAMESPACE_DESCRIPTION = (
    "Datasets of ltdt-jax, a JAX reimplementation of the Language-Teachable Decision Transformer "
    "(Xi et al., EMNLP 2024): trajectories of a perturbed expert in Messenger, HomeGrid, MetaWorld, ALFWorld "
    "and a toy world, each observation holding the state, the task description and the step's language "
    "feedback. Make the environments with `import envs` (this repository) and `recover_environment()`.")
REFERENCE_SEED_OFFSET = 1_000_000  # the evaluation's episode seeds (experiments.presets.EVAL_SEED_OFFSET)
REFERENCE_EPISODES = 20
# What evaluation adds to an environment's keyword arguments (experiments.presets.EVAL_ENV_KWARGS,
# which this layer does not import): ALFWorld evaluates on the held-out games.
EVAL_ENV_KWARGS = {"alfworld": {"split": "eval"}}
NO_REFERENCE_SCORES = {"alfworld"}  # an episode costs seconds: not cheap to measure
REPO_ROOT = Path(__file__).resolve().parents[1]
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


def _env_kwargs(meta: dict, evaluation: bool = False) -> dict:
    """The keyword arguments of the environment the dataset was generated in (its task set's and
    the generator's), or with ``evaluation`` of the one its agents are evaluated in (the task
    set the paper's protocol evaluates on: MetaWorld's disturbances)."""
    from envs.registry import get_spec

    spec = get_spec(meta["env"])
    task_set = meta.get("task_set")
    if evaluation and task_set in spec.tasks:
        task_set = spec.eval_task_set(task_set)
    kwargs = dict(spec.tasks[task_set].env_kwargs) if task_set in spec.tasks else {}
    kwargs.update((meta.get("generator") or {}).get("env_kwargs") or {})
    if evaluation:
        kwargs.update(EVAL_ENV_KWARGS.get(meta["env"], {}))
    return kwargs


def _env_spec_and_spaces(meta: dict):
    """The registered env with the dataset's task-set keyword arguments: its EnvSpec, the state
    space and the action space (making the environment once, as Minari would)."""
    import gymnasium

    import envs  # noqa: F401  (registers the ids)

    env = gymnasium.make(_gym_id(meta["env"]), **_env_kwargs(meta))
    try:
        state_space = env.observation_space
        if isinstance(state_space, gymnasium.spaces.Dict):  # ALFWorld's id observes {state, text}
            state_space = state_space["state"]
        return env.spec, state_space, env.action_space
    finally:
        env.close()


def _eval_env_spec(meta: dict):
    import gymnasium

    env = gymnasium.make(_gym_id(meta["env"]), **_env_kwargs(meta, evaluation=True))
    try:
        return env.spec
    finally:
        env.close()


def _state_of(obs):
    return obs["state"] if isinstance(obs, dict) else obs


def replayed_infos(env, seed: int, actions: np.ndarray, states: np.ndarray, where: str) -> dict[str, list]:
    """Each step's plain ``info`` (reset's, then one per action) of the episode from ``seed``
    replayed with ``actions`` in the gymnasium id ``env``; the states it passes through must be
    the stored ``states``, or the infos would describe another episode."""
    obs, info = env.reset(seed=int(seed))
    infos = [info]
    for t, action in enumerate(actions):
        if not np.allclose(np.asarray(_state_of(obs), np.float64), np.asarray(states[t], np.float64), atol=1e-5):
            raise DatasetError(
                f"{where}: replaying its actions from seed {seed} reaches another state at step {t} than the one "
                "stored, so its infos cannot be recovered; export without them (--no-infos)")
        obs, _, _, _, info = env.step(action)
        infos.append(info)
    return {k: [i[k] for i in infos] if isinstance(infos[0][k], str) else np.asarray([i[k] for i in infos])
            for k in infos[0]}


def reference_scores(env_id: str, kwargs: dict, episodes: int) -> tuple[float, float]:
    """(random, expert): the mean return of a uniform random policy and of the expert (its
    ``info["expert_action"]``) over ``episodes`` episodes of the gymnasium id with ``kwargs``."""
    import gymnasium

    env = gymnasium.make(env_id, **kwargs)
    env.action_space.seed(0)
    means = []
    try:
        for expert in (False, True):
            returns = []
            for i in range(episodes):
                _, info = env.reset(seed=REFERENCE_SEED_OFFSET + i)
                total, done = 0.0, False
                while not done:
                    action = info["expert_action"] if expert and info["expert_action_valid"] else env.action_space.sample()
                    _, reward, terminated, truncated, info = env.step(action)
                    total, done = total + float(reward), terminated or truncated
                returns.append(total)
            means.append(float(np.mean(returns)))
    finally:
        env.close()
    return means[0], means[1]


def episode_checksum(state, actions, rewards, terminations, truncations, texts: dict[str, list[str]]) -> str:
    """SHA-256 of one Minari episode's arrays (their dtype, shape and bytes) and its texts."""
    h = hashlib.sha256()
    for array in (state, np.asarray(actions, np.int64), np.asarray(rewards, np.float64),
                  np.asarray(terminations, bool), np.asarray(truncations, bool)):
        array = np.ascontiguousarray(array)
        h.update(f"{array.dtype.str}{array.shape}".encode())
        h.update(array.tobytes())
    h.update(json.dumps({k: [str(t) for t in v] for k, v in texts.items()}, sort_keys=True).encode())
    return h.hexdigest()


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(REPO_ROOT), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() or None if done.returncode == 0 else None


def git_code_permalink() -> str | None:
    """The code that made the data: ``<remote>/tree/<commit>`` (GitHub), else ``<remote or
    ltdt-jax>@<commit>``, marked where the working tree had uncommitted changes."""
    commit = _git("rev-parse", "HEAD")
    if commit is None:
        return None
    remote = _git("remote", "get-url", "origin")
    if remote and "github.com" in remote:
        remote = remote.replace("git@github.com:", "https://github.com/").removesuffix(".git")
        link = f"{remote}/tree/{commit}"
    else:
        link = f"{remote or 'ltdt-jax'}@{commit}"
    return link + (" (with uncommitted changes)" if _git("status", "--porcelain", "--untracked-files=no") else "")


def _portable(meta: dict) -> dict:
    """``meta`` without machine paths: the pool as its file name and SHA-256."""
    out = dict(meta)
    pool = out.get("pool")
    if isinstance(pool, (str, os.PathLike)):
        path = Path(pool)
        out["pool"] = {"name": path.name,
                       "sha256": hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None}
    return out


def _describe_namespace(dataset_id: str) -> None:
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.namespace import create_namespace, get_namespace_metadata, list_local_namespaces, \
        update_namespace_metadata

    namespace = parse_dataset_id(dataset_id)[0]
    if namespace is None:
        return
    if namespace not in list_local_namespaces():
        create_namespace(namespace, description=NAMESPACE_DESCRIPTION)
    elif not get_namespace_metadata(namespace).get("description"):
        update_namespace_metadata(namespace, description=NAMESPACE_DESCRIPTION)


def to_minari(dataset_path: str | os.PathLike, dataset_id: str, *, author: str | None = None,
              author_email: str | None = None, code_permalink: str | None = None,
              description: str | None = None, overwrite: bool = False, infos: bool = True,
              reference_episodes: int | None = None):
    """Write the dataset directory ``dataset_path`` as the Minari dataset ``dataset_id``.

    Returns the ``minari.MinariDataset``. A dataset whose H+F embeddings are the mean of two
    sentences (``combine="mean"``) is refused: its text does not determine its embeddings.
    ``author``, ``author_email`` and ``code_permalink`` default to git's; ``infos=False`` skips
    the replay that recovers each step's info; ``reference_episodes`` (default 20, none for
    ALFWorld; 0 for none) sets the episodes each reference score is the mean of.
    """
    import gymnasium
    import minari
    from minari.data_collector import EpisodeBuffer
    from minari.storage import get_dataset_path

    dataset = load_dataset(dataset_path)
    meta = dict(dataset.meta)
    if meta.get("combine", "join") != "join":
        raise DatasetError(
            f"{dataset_path}: its H+F embeddings are the mean of two sentences (combine={meta['combine']!r}), "
            "which the joined text it keeps cannot reproduce; export a dataset made with combine='join'"
        )
    where = get_dataset_path(dataset_id)
    if where.exists() and not overwrite:
        raise FileExistsError(f"a Minari dataset {dataset_id} already exists in {where}; pass overwrite=True "
                              "(--overwrite) to replace it")
    seeds = meta.get("trajectory_seeds")
    if infos and seeds is None:
        raise DatasetError(f"{dataset_path}: its meta.json has no trajectory_seeds, so its infos cannot be "
                           "replayed; export without them (--no-infos)")
    env_spec, state_space, action_space = _env_spec_and_spaces(meta)
    discrete = isinstance(action_space, gymnasium.spaces.Discrete)
    obs_text = dataset.obs_text_ids is not None
    tasks = [dataset.tasks[i] for i in dataset.task_ids]
    replay = gymnasium.make(env_spec) if infos else None
    episodes, checksums = [], []
    try:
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
            actions = (dataset.actions[i, :L, 0] if discrete else dataset.actions[i, :L]).astype(np.int64)
            rewards = dataset.rewards[i, :L].astype(np.float64)
            terminated = bool(rewards[-1] != 0)
            terminations, truncations = [False] * (L - 1) + [terminated], [False] * (L - 1) + [not terminated]
            step_infos = None
            if replay is not None:
                step_infos = replayed_infos(replay, seeds[i], actions, dataset.states[i, :L],
                                            f"{dataset_path} episode {i}")
            checksums.append(episode_checksum(observations["state"], actions, rewards, terminations, truncations,
                                              _texts(observations)))
            episodes.append(EpisodeBuffer(
                id=i, seed=None if seeds is None else int(seeds[i]), observations=observations, actions=actions,
                rewards=rewards, terminations=terminations, truncations=truncations, infos=step_infos,
            ))
    finally:
        if replay is not None:
            replay.close()
    spaces = {"state": state_space,
              **{f: _text_space(sorted({t for e in episodes for t in e.observations[f]})) for f in TEXT_FIELDS}}
    if obs_text:
        spaces[OBS_TEXT_FIELD] = _text_space(sorted({t for e in episodes for t in e.observations[OBS_TEXT_FIELD]}))
    observation_space = gymnasium.spaces.Dict(spaces)

    eval_spec = _eval_env_spec(meta)
    if reference_episodes is None:
        reference_episodes = 0 if meta["env"] in NO_REFERENCE_SCORES else REFERENCE_EPISODES
    ref_min = ref_max = None
    if reference_episodes > 0:
        ref_min, ref_max = reference_scores(_gym_id(meta["env"]), _env_kwargs(meta, evaluation=True),
                                            reference_episodes)
    if where.exists():
        shutil.rmtree(where)
    try:
        _describe_namespace(dataset_id)
        out = minari.create_dataset_from_buffers(
            dataset_id, episodes, env=env_spec, eval_env=eval_spec, observation_space=observation_space,
            action_space=action_space, algorithm_name="ltdt_jax.generate: perturbed expert (Algorithm 1)",
            author=author or _git("config", "user.name"), author_email=author_email or _git("config", "user.email"),
            code_permalink=code_permalink or git_code_permalink(),
            ref_min_score=ref_min, ref_max_score=ref_max, num_episodes_average_score=max(reference_episodes, 1),
            description=description or (
                f"{meta['env']} trajectories of the perturbed expert, task set {meta.get('task_set')!r}, "
                f"language {meta.get('language_setting')!r}: each observation holds the state, the task "
                "description and the step's feedback sentence"
                + ("; each step's info holds the expert's action and the feedback's template keys" if infos else "")
                + (f"; reference scores: mean return of a random policy and of the expert over {reference_episodes} "
                   "evaluation episodes" if ref_max is not None else "")),
            data_format="hdf5", jpeg_encoding=False,
        )
        out.storage.update_metadata({META_KEY: json.dumps(_portable(meta), default=json_default),
                                     CHECKSUM_KEY: json.dumps(checksums)})
    except BaseException:
        shutil.rmtree(where, ignore_errors=True)  # leave no half-written dataset behind
        raise
    return out


def _texts(observations) -> dict[str, list[str]]:
    return {k: list(observations[k]) for k in (*TEXT_FIELDS, OBS_TEXT_FIELD) if k in observations}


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
    import minari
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
    import gymnasium

    raw = source.storage.metadata.get(CHECKSUM_KEY)
    checksums = json.loads(raw) if raw else None
    state_space, action_space = source.observation_space["state"], source.action_space
    for episode in episodes:
        i, obs = episode.id, episode.observations
        state = np.asarray(obs["state"])
        if checksums is not None:
            if i >= len(checksums) or checksums[i] != episode_checksum(
                    state, episode.actions, episode.rewards, episode.terminations, episode.truncations, _texts(obs)):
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
    import gymnasium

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


def main(argv=None) -> None:
    """``python -m ltdt_jax.minari_io export DATASET_DIR --minari NAME``."""
    parser = argparse.ArgumentParser(prog="python -m ltdt_jax.minari_io", description="Minari datasets.")
    commands = parser.add_subparsers(dest="command", required=True)
    export = commands.add_parser("export", help="write a generated dataset directory as a Minari dataset")
    export.add_argument("dataset", type=Path, help="a dataset directory, e.g. runs/<run>/data/<key>/pool_hf")
    export.add_argument("--minari", required=True, metavar="NAME",
                        help="Minari dataset id, e.g. ltdt/toy-pool_hf-v0, written under $MINARI_DATASETS_PATH "
                             "(default ~/.minari/datasets)")
    export.add_argument("--overwrite", action="store_true", help="replace a Minari dataset of that id")
    export.add_argument("--author", default=None, help="author recorded in the Minari metadata (default: git "
                        "config user.name)")
    export.add_argument("--author-email", default=None, help="author's contact (default: git config user.email)")
    export.add_argument("--code-permalink", default=None, help="link to the code version that made the data "
                        "(default: this repository's commit, from git)")
    export.add_argument("--reference-episodes", type=int, default=None, metavar="N",
                        help=f"evaluation episodes of the random policy and of the expert behind ref_min_score and "
                             f"ref_max_score (default {REFERENCE_EPISODES}; ALFWorld: none; 0: none)")
    export.add_argument("--no-infos", action="store_true",
                        help="do not replay the episodes to record each step's info (expert action, feedback keys)")
    args = parser.parse_args(argv)
    if args.reference_episodes is not None and args.reference_episodes < 0:
        parser.error(f"--reference-episodes must be 0 or more, got {args.reference_episodes}")
    try:
        out = to_minari(args.dataset, args.minari, author=args.author, author_email=args.author_email,
                        code_permalink=args.code_permalink, overwrite=args.overwrite, infos=not args.no_infos,
                        reference_episodes=args.reference_episodes)
    except (DatasetError, ValueError, FileExistsError) as err:
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        raise SystemExit(2)
    print(f"wrote Minari dataset {args.minari}: {out.total_episodes} episodes, {out.total_steps} steps, "
          f"in {Path(out.storage.data_path).parent}")


__all__ = ["META_KEY", "CHECKSUM_KEY", "to_minari", "from_minari", "minari_meta", "describe", "main"]


if __name__ == "__main__":
    main()
