"""Generated datasets written as Minari datasets (the ``minari`` package, hdf5 storage).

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

runs ``to_minari`` (``ltdt_jax.minari_io`` is the command); ``ltdt_jax.minari_import`` reads such a
dataset back. Datasets are written to ``$MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``).
``minari`` is imported only inside the functions that use it: it is an optional dependency (the
``[minari]`` extra).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import string
import subprocess
from pathlib import Path
from typing import Sequence

import gymnasium
import numpy as np

import envs
from envs.registry import get_spec
from ltdt_jax.data import DatasetError, json_default, load_dataset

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


def _gym_id(env_name: str) -> str:
    for env_id, name in envs.ENV_OF_GYM_ID.items():
        if name == env_name:
            return env_id
    raise DatasetError(f"environment {env_name!r} has no gymnasium id; known: {sorted(set(envs.ENV_OF_GYM_ID.values()))}")


def _text_space(texts: Sequence[str]):
    charset = set(string.printable).union(*map(set, texts)) if texts else set(string.printable)
    longest = max((len(t) for t in texts), default=0)
    return gymnasium.spaces.Text(max(1024, longest), min_length=0, charset="".join(sorted(charset)))


def _env_kwargs(meta: dict, evaluation: bool = False) -> dict:
    """The keyword arguments of the environment the dataset was generated in (its task set's and
    the generator's), or with ``evaluation`` of the one its agents are evaluated in (the task
    set the paper's protocol evaluates on: MetaWorld's disturbances)."""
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
    env = gymnasium.make(_gym_id(meta["env"]), **_env_kwargs(meta))
    try:
        state_space = env.observation_space
        if isinstance(state_space, gymnasium.spaces.Dict):  # ALFWorld's id observes {state, text}
            state_space = state_space["state"]
        return env.spec, state_space, env.action_space
    finally:
        env.close()


def _eval_env_spec(meta: dict):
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


def episode_texts(observations) -> dict[str, list[str]]:
    """An episode's texts by field, as ``episode_checksum`` takes them."""
    return {k: list(observations[k]) for k in (*TEXT_FIELDS, OBS_TEXT_FIELD) if k in observations}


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
    from minari.dataset.minari_dataset import parse_dataset_id  # optional: the [minari] extra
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
    import minari  # optional: the [minari] extra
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
                                              episode_texts(observations)))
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


__all__ = ["META_KEY", "CHECKSUM_KEY", "to_minari", "episode_checksum", "git_code_permalink"]
