"""The trajectory-set format: fixed-length padded NumPy arrays in a directory, written atomically.

A dataset directory holds one ``.npy`` file per array and ``meta.json``:

    states        [N, T, *S]   any dtype (float vectors, uint8 images, int tile ids)
    actions       [N, T, A]    int32 class ids per head (or float32 for continuous actions)
    rewards       [N, T]       float32, the reward received after each step's action
    valid         [N, T]       bool, true on real steps (padding is at the end of each row)
    task_ids      [N]          int32 rows of ``task_table``
    task_table    [M, D]       float32 sentence embeddings of the task descriptions
    lang_ids      [N, T]       int32 rows of ``lang_table`` (the feedback at each step)
    lang_table    [U, D]       float32 embeddings: each distinct sentence is embedded once
    obs_text_ids  [N, T]       int32 rows of ``lang_table`` (optional: text observations)
    state_mean, state_std      float32 normalisation statistics of the states
    image_mean, image_std      float32 per-pixel statistics of the images rendered from tile-id
                               views (optional: HomeGrid)

``meta.json`` holds the sentence and task texts, the environment, language setting, embedding
model, generator configuration and seeds, expert lengths where known, the schema version, and the
shape, dtype and SHA-256 of every array. ``load_dataset`` checks all of them and raises a
``DatasetError`` that names the file, the field and what is wrong.

A dataset can be exported as a Minari dataset (``ltdt_jax.minari_export``, with the command
``ltdt_jax.minari_io``; needs the ``minari`` extra):

    python -m ltdt_jax.minari_io export runs/rq1-toy-smoke/data/<key>/pool_hf --minari ltdt/toy-pool_hf-v0
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import runpy
import shutil
import uuid
from pathlib import Path
from typing import Any, Mapping

import numpy as np

SCHEMA_VERSION = 1
REQUIRED = ("states", "actions", "rewards", "valid", "task_ids", "task_table", "lang_ids",
            "lang_table", "state_mean", "state_std")
OPTIONAL = ("obs_text_ids", "image_mean", "image_std")


class DatasetError(ValueError):
    """A dataset on disk is missing, corrupt or does not fit; the message says which and why."""


@dataclasses.dataclass
class Dataset:
    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    valid: np.ndarray
    task_ids: np.ndarray
    task_table: np.ndarray
    lang_ids: np.ndarray
    lang_table: np.ndarray
    state_mean: np.ndarray
    state_std: np.ndarray
    sentences: list[str]
    tasks: list[str]
    meta: dict[str, Any]
    obs_text_ids: np.ndarray | None = None
    image_mean: np.ndarray | None = None
    image_std: np.ndarray | None = None

    @property
    def num_trajectories(self) -> int:
        return self.states.shape[0]

    @property
    def max_length(self) -> int:
        return self.states.shape[1]

    @property
    def lengths(self) -> np.ndarray:
        return self.valid.sum(1)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {name: getattr(self, name) for name in REQUIRED}
        out.update({name: getattr(self, name) for name in OPTIONAL if getattr(self, name) is not None})
        return out

    def validate(self, where: str = "dataset") -> None:
        """Cross-field consistency; raises ``DatasetError``."""

        def fail(field, msg):
            raise DatasetError(f"{where}: field {field!r}: {msg}")

        N, T = self.valid.shape
        for name in ("states", "actions", "rewards", "lang_ids", "obs_text_ids"):
            arr = getattr(self, name)
            if arr is not None and arr.shape[:2] != (N, T):
                fail(name, f"leading shape {arr.shape[:2]} differs from valid's {(N, T)}")
        if self.actions.ndim != 3:
            fail("actions", f"must be [N, T, A], got shape {self.actions.shape}")
        if self.task_ids.shape != (N,):
            fail("task_ids", f"shape {self.task_ids.shape}, expected {(N,)}")
        if self.valid.dtype != np.bool_:
            fail("valid", f"dtype {self.valid.dtype}, expected bool")
        # Each row is a prefix of real steps followed by padding.
        lengths = self.valid.sum(1)
        if not np.array_equal(self.valid, np.arange(T)[None] < lengths[:, None]):
            fail("valid", "each row must be real steps followed only by padding")
        if (lengths == 0).any():
            fail("valid", f"trajectory {int(np.argmin(lengths))} has no steps")
        for ids, table in (("lang_ids", "lang_table"), ("obs_text_ids", "lang_table"), ("task_ids", "task_table")):
            arr = getattr(self, ids)
            if arr is None:
                continue
            rows = getattr(self, table).shape[0]
            if arr.size and (arr.min() < 0 or arr.max() >= rows):
                fail(ids, f"ids must lie in [0, {rows}) (rows of {table}), found [{arr.min()}, {arr.max()}]")
        if self.lang_table.shape[1] != self.task_table.shape[1]:
            fail("task_table", f"width {self.task_table.shape[1]} differs from lang_table's {self.lang_table.shape[1]}")
        if len(self.sentences) != self.lang_table.shape[0]:
            fail("sentences", f"{len(self.sentences)} texts for {self.lang_table.shape[0]} lang_table rows")
        if len(self.tasks) != self.task_table.shape[0]:
            fail("tasks", f"{len(self.tasks)} texts for {self.task_table.shape[0]} task_table rows")
        if not np.all(np.isfinite(self.state_std)) or (self.state_std <= 0).any():
            fail("state_std", "must be finite and positive")


def returns_to_go(rewards: np.ndarray, valid: np.ndarray, scale: float) -> np.ndarray:
    """Undiscounted suffix sums of the rewards of real steps, divided by ``scale``: [N, T]."""
    r = np.where(valid, rewards, 0.0).astype(np.float64)
    return (np.flip(np.cumsum(np.flip(r, 1), 1), 1) / scale).astype(np.float32)


# A feature whose std is below this is constant in the data: it gets std 1, not its own. Dividing
# by a near-zero std would turn any change the data never showed into a huge input: MetaWorld's
# peg height is 0.1 in every assembly state and 0.11 on the hammer task, so the assembly agents
# saw (0.11 - 0.1) / 1e-6 = 10,000 there (RQ2 without adaptation).
CONSTANT_STD = 1e-6


def safe_std(std: np.ndarray) -> np.ndarray:
    """``std + 1e-6``, and 1 where a feature is constant (std below ``CONSTANT_STD``)."""
    return np.where(std < CONSTANT_STD, 1.0, std + 1e-6)


def stored_std(std: np.ndarray) -> np.ndarray:
    """A std as the model reads it: 1 where a feature was constant. Datasets and checkpoints written
    before ``safe_std`` hold ``0 + 1e-6`` there."""
    std = np.asarray(std, np.float32)
    return np.where(std <= 2 * CONSTANT_STD, np.float32(1.0), std)


def vector_state_stats(states: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature mean and std over real steps (``safe_std``: constant features get std 1)."""
    x = states[valid].astype(np.float64)
    return x.mean(0).astype(np.float32), safe_std(x.std(0)).astype(np.float32)


def tile_image_stats(tile_ids: np.ndarray, valid: np.ndarray, atlas: np.ndarray):
    """Per-pixel mean and std of the images rendered from tile-id views, without rendering them.

    The pixel at view cell (v, w) is ``atlas[id]`` for that cell's id, so its moments are the
    atlas sprites weighted by the histogram of ids at that cell.
    """
    ids = tile_ids[valid]  # [n, V, W]
    num_tiles, P = atlas.shape[0], atlas.shape[1]
    V, W = ids.shape[1:]
    a = atlas.astype(np.float64)
    mean = np.zeros((V, P, W, P, a.shape[-1]))
    second = np.zeros_like(mean)
    for v in range(V):
        for w in range(W):
            freq = np.bincount(ids[:, v, w].astype(np.int64), minlength=num_tiles) / len(ids)
            mean[v, :, w] = np.einsum("t,tpqc->pqc", freq, a)
            second[v, :, w] = np.einsum("t,tpqc->pqc", freq, a**2)
    var = second - mean**2  # a constant pixel's is float64 rounding, up to ~1e-11 at 255: that is 0
    std = safe_std(np.sqrt(np.where(var <= 1e-9 * np.maximum(second, 1.0), 0.0, var)))
    shape = (V * P, W * P, a.shape[-1])
    return mean.reshape(shape).astype(np.float32), std.reshape(shape).astype(np.float32)


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_dataset(dataset: Dataset, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write atomically: into a temporary sibling directory, then rename it to ``path``."""
    path = Path(path)
    dataset.validate(str(path))
    if path.exists() and not overwrite:
        raise FileExistsError(f"dataset {path} already exists; pass overwrite=True to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        entries = {}
        for name, arr in dataset.arrays().items():
            file = tmp / f"{name}.npy"
            np.save(file, np.ascontiguousarray(arr), allow_pickle=False)
            entries[name] = {"shape": list(arr.shape), "dtype": str(arr.dtype), "sha256": file_sha256(file)}
        meta = dict(dataset.meta, schema_version=SCHEMA_VERSION, arrays=entries)
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
        (tmp / "texts.json").write_text(json.dumps({"sentences": dataset.sentences, "tasks": dataset.tasks}))
        if path.exists():  # swap in the new directory, then drop the old one
            old = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(path, old)
            os.rename(tmp, path)
            shutil.rmtree(old)
        else:
            os.rename(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def content_checksums(path: str | os.PathLike) -> dict[str, str]:
    """{array name: SHA-256} of a dataset directory, from its meta.json (nothing else is read): what
    a cache keys on, so that a moved or copied dataset keeps its key."""
    meta_file = Path(path) / "meta.json"
    try:
        entries = json.loads(meta_file.read_text())["arrays"]
        return {name: entry["sha256"] for name, entry in sorted(entries.items())}
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise DatasetError(f"{meta_file} cannot be read ({type(err).__name__}: {err}): delete {Path(path)} "
                           "to generate the dataset again") from None


def load_dataset(path: str | os.PathLike, verify_checksums: bool = True) -> Dataset:
    """Read and validate a dataset directory; every problem raises ``DatasetError``."""
    path = Path(path)
    meta_file = path / "meta.json"
    if not meta_file.is_file():
        raise DatasetError(f"{path} is not a dataset: {meta_file} is missing")
    try:
        meta = json.loads(meta_file.read_text())
        texts = json.loads((path / "texts.json").read_text())
    except (OSError, ValueError) as err:  # ValueError: JSONDecodeError, UnicodeDecodeError (damaged bytes)
        raise DatasetError(f"{path}: cannot read meta.json / texts.json: {err}") from None
    version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        raise DatasetError(
            f"{meta_file}: schema_version {version!r}, this code reads {SCHEMA_VERSION}; "
            "regenerate the dataset with this version"
        )
    entries = meta.get("arrays", {})
    arrays = {}
    for name in REQUIRED + OPTIONAL:
        if name not in entries:
            if name in REQUIRED:
                raise DatasetError(f"{meta_file}: field {name!r} is missing from 'arrays'")
            continue
        file = path / f"{name}.npy"
        entry = entries[name]
        if not file.is_file():
            raise DatasetError(f"{file}: field {name!r}: file is missing")
        if verify_checksums and file_sha256(file) != entry["sha256"]:
            raise DatasetError(f"{file}: field {name!r}: checksum mismatch (file corrupt or edited)")
        try:
            arr = np.load(file, allow_pickle=False)
        except Exception as err:  # numpy raises several types for a damaged file
            raise DatasetError(f"{file}: field {name!r}: cannot be read: {err}") from None
        if list(arr.shape) != entry["shape"] or str(arr.dtype) != entry["dtype"]:
            raise DatasetError(
                f"{file}: field {name!r}: shape {arr.shape} dtype {arr.dtype}, but meta.json says "
                f"shape {tuple(entry['shape'])} dtype {entry['dtype']}"
            )
        arrays[name] = arr
    meta = {k: v for k, v in meta.items() if k != "arrays"}
    dataset = Dataset(**arrays, sentences=texts["sentences"], tasks=texts["tasks"], meta=meta)
    dataset.validate(str(path))
    return dataset


def check_compatible(dataset: Dataset, cfg, where: str = "dataset") -> None:
    """Refuse a dataset that does not fit a ``ModelConfig``, saying which part differs."""
    state_shape = tuple(dataset.states.shape[2:])
    if state_shape != tuple(cfg.state_shape):
        raise DatasetError(f"{where}: states have shape {state_shape}, the model expects {tuple(cfg.state_shape)}")
    if dataset.actions.shape[2] != cfg.action_width:
        raise DatasetError(
            f"{where}: actions have {dataset.actions.shape[2]} components, the model expects {cfg.action_width}"
        )
    if cfg.action_heads:
        real = dataset.actions[dataset.valid]
        for i, n in enumerate(cfg.action_heads):
            if real[:, i].size and (real[:, i].min() < 0 or real[:, i].max() >= n):
                raise DatasetError(
                    f"{where}: action head {i} has ids in [{real[:, i].min()}, {real[:, i].max()}], "
                    f"the model has {n} classes"
                )
    if dataset.lang_table.shape[1] != cfg.lang_dim:
        raise DatasetError(
            f"{where}: sentence embeddings are {dataset.lang_table.shape[1]}-d, the model expects "
            f"{cfg.lang_dim} (embedding model {dataset.meta.get('embedding_model')!r})"
        )
    if cfg.obs_text and dataset.obs_text_ids is None:
        raise DatasetError(f"{where}: the model reads text observations but the dataset has no obs_text_ids")


def json_default(x):
    """``json.dumps(default=...)`` for NumPy scalars and arrays and paths (metadata and results)."""
    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"cannot serialise {type(x)}")


def stats_dict(dataset: Dataset, atlas: np.ndarray | None = None, normalise: bool = True) -> Mapping[str, np.ndarray]:
    """The ``stats`` the model reads: state mean/std, or, for tile views rendered through a
    sprite ``atlas``, the per-pixel image statistics and the atlas itself; ``normalise=False``
    gives mean 0 and std 1 of the same shapes (``ModelConfig.state_norm="none"``)."""
    if atlas is None:
        stats = {"mean": dataset.state_mean, "std": stored_std(dataset.state_std)}
    elif dataset.image_mean is not None:
        stats = {"mean": dataset.image_mean, "std": stored_std(dataset.image_std), "atlas": atlas}
    else:
        mean, std = tile_image_stats(dataset.states, dataset.valid, atlas)
        stats = {"mean": mean, "std": std, "atlas": atlas}
    if not normalise:
        stats.update(mean=np.zeros_like(stats["mean"]), std=np.ones_like(stats["std"]))
    if "silence_id" in dataset.meta:  # the silence embedding, for ModelConfig.pad_language="silence"
        stats["empty_lang"] = dataset.lang_table[int(dataset.meta["silence_id"])]
    return stats


if __name__ == "__main__":
    # ``python -m ltdt_jax.data export DATASET_DIR --minari NAME``, the Minari export's first home, runs
    # the command ``python -m ltdt_jax.minari_io`` with the same arguments, by name: that command imports
    # this module, which as a library never imports it back.
    runpy.run_module("ltdt_jax.minari_io", run_name="__main__", alter_sys=True)
