"""Orbax checkpoints of a training run: the train state, the normalisation statistics and the
configs together, so that evaluation needs nothing but the checkpoint directory.

Orbax writes each step into a temporary directory and renames it when complete, so a run killed
mid-save keeps its previous checkpoint. Each finished step also holds ``files.sha256.json``, the
SHA-256 of every file Orbax wrote for it, checked before Orbax reads any of them, and its ``meta``
a SHA-256 of every array of the train state, checked after: a damaged file is refused with its
name and the folder to delete, never evaluated (``CheckpointError``), and so are non-finite
parameters (when ``ltdt_jax.agent.load_agent`` reads an agent back). The manifest is also the
mark of a step this project wrote (``written_here``): a folder that holds numbered folders of
anything else is refused as not an agent's, naming what was expected, and nothing in it is ever
called damaged.
"""
from __future__ import annotations

import errno
import hashlib
import json
import logging
import os
import shutil
import sys
from pathlib import Path
from typing import Any, Mapping

import jax
import numpy as np
import orbax.checkpoint as ocp

from ltdt_jax.config import ModelConfig, TrainConfig, to_dict
from ltdt_jax.data import file_sha256
from ltdt_jax.errors import CheckpointError


def array_checksums(tree: Any) -> dict[str, str] | None:
    """{leaf path: SHA-256 of dtype, shape and bytes} of a pytree's arrays; None when some leaf is
    held partly by other processes (a multi-process run), which is then not checked."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    if any(isinstance(x, jax.Array) and not x.is_fully_addressable for _, x in leaves):
        return None
    out = {}
    for path, leaf in leaves:
        x = np.ascontiguousarray(np.asarray(leaf))
        out[jax.tree_util.keystr(path)] = hashlib.sha256(f"{x.dtype}{x.shape}".encode() + x.tobytes()).hexdigest()
    return out


FILES_MANIFEST = "files.sha256.json"


def file_digests(step_dir: Path) -> dict[str, str]:
    """{path relative to ``step_dir``: SHA-256 of its bytes} of every file of a checkpoint step
    but the manifest itself."""
    return {str(p.relative_to(step_dir)): file_sha256(p)
            for p in sorted(step_dir.rglob("*")) if p.is_file() and p.name != FILES_MANIFEST}


ITEMS = ("state", "stats", "meta")
AGENT_FOLDERS = "a trained agent's directory (runs/<command>-<env>-<preset>/agents/<name>) or its checkpoints/ folder"


def _has_items(step_dir: Path) -> bool:
    return all((step_dir / item).is_dir() for item in ITEMS)


def has_step(directory: str | os.PathLike, step: int) -> bool:
    """Whether ``directory`` holds the finished checkpoint of ``step`` (no Orbax call)."""
    step_dir = Path(directory) / str(int(step))
    return step_dir.is_dir() and _has_items(step_dir)


def written_here(step_dir: Path) -> bool:
    """Whether a numbered folder is a checkpoint step this project wrote: it holds the file
    manifest every save writes last, or (a step saved before the manifest existed, or killed just
    before it) Orbax's folders of our three items. Only such a folder is ever called damaged, with
    advice to delete it."""
    return (step_dir / FILES_MANIFEST).is_file() or _has_items(step_dir)


def check_checkpoint_folder(directory: Path) -> None:
    """Refuse, before Orbax is asked (its manager creates a missing folder and reads any numbered
    one as a step), a folder that is not a checkpoints folder this project wrote: naming it and
    what was expected, never advising to delete anything in it."""
    if not directory.is_dir():
        raise CheckpointError(f"{directory} is not a folder: pass {AGENT_FOLDERS}")
    steps = sorted((p for p in directory.iterdir() if p.name.isdigit() and p.is_dir()), key=lambda p: int(p.name))
    if not steps:
        raise CheckpointError(f"no checkpoint in {directory}: train an agent first (it writes <run>/checkpoints)")
    foreign = [p for p in steps if not written_here(p)]
    if foreign:
        raise CheckpointError(
            f"{directory} is not a trained agent's checkpoints folder: its folder {foreign[-1].name}/ is not a "
            f"checkpoint step written by ltdt-jax (expected {FILES_MANIFEST}, or the folders {', '.join(ITEMS)}, in "
            f"it); pass {AGENT_FOLDERS}")


def _is_closed_loop_callback(unraisable) -> bool:
    return isinstance(unraisable.exc_value, RuntimeError) and str(unraisable.exc_value) == "Event loop is closed"


class _DropUnretrievedTaskErrors(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(("Task exception was never retrieved",
                                                   "Future exception was never retrieved"))


def quiet_failed_restore() -> None:
    """After a failed restore, Orbax's reads of the checkpoint's other items can still finish:
    their TensorStore callbacks land on Orbax's event loop, closed by then (Python prints "Exception
    ignored ... Event loop is closed"), and their own failures, never retrieved, are logged by
    asyncio with a traceback when the tasks are collected, at exit if not before (both seen after
    the one-line error, in the fault-injection test). The failure is reported as a
    ``CheckpointError``, so from then on this process drops those two and passes every other
    unraisable error and asyncio record on. Installed after any failed restore, and before reading
    a step without a file manifest, whose leftover reads can fail while Orbax is still raising."""
    asyncio_log = logging.getLogger("asyncio")
    if not any(isinstance(f, _DropUnretrievedTaskErrors) for f in asyncio_log.filters):
        asyncio_log.addFilter(_DropUnretrievedTaskErrors())
    if getattr(sys.unraisablehook, "drops_closed_loop_callbacks", False):
        return
    previous = sys.unraisablehook

    def hook(unraisable):
        if not _is_closed_loop_callback(unraisable):
            previous(unraisable)

    hook.drops_closed_loop_callbacks = True
    sys.unraisablehook = hook


class Checkpointer:
    """A thin wrapper over ``ocp.CheckpointManager`` with items ``state``, ``stats``, ``meta``."""

    def __init__(self, directory: str | os.PathLike, max_to_keep: int = 3):
        self.directory = Path(directory).absolute()
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
        self.manager = ocp.CheckpointManager(self.directory, options=options)
        self._verified: set[int] = set()

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def step_dir(self, step: int) -> Path:
        return self.directory / str(int(step))

    def save(self, step: int, state: Any, stats: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
        stats = {k: np.asarray(v) for k, v in stats.items()}
        self.check_space(step, (state, stats))
        checksums = {"state": array_checksums(state), "stats": array_checksums(stats)}
        self.manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state),
                stats=ocp.args.StandardSave(stats),
                meta=ocp.args.JsonSave(dict(meta, checksums=checksums)),
            ),
        )
        self.manager.wait_until_finished()
        if jax.process_count() == 1:  # with several processes, other hosts' files may not be here yet
            step_dir = self.step_dir(step)
            tmp = step_dir / (FILES_MANIFEST + ".tmp")
            tmp.write_text(json.dumps(file_digests(step_dir), indent=0, sort_keys=True))
            os.replace(tmp, step_dir / FILES_MANIFEST)
            self._verified.add(int(step))

    def check_space(self, step: int, trees: Any) -> None:
        """Refuse to start a save the disk has no room for (an ``OSError`` ENOSPC naming the step's
        folder): Orbax's writer threads, failing one by one on a full disk, log hundreds of lines of
        tracebacks before the failure reaches the caller. The arrays' bytes and 256 KiB of metadata
        bound what Orbax writes (it compresses the arrays)."""
        need = sum(getattr(x, "nbytes", 0) for x in jax.tree_util.tree_leaves(trees)) + (256 << 10)
        free = shutil.disk_usage(self.directory).free
        if free < need:
            raise OSError(errno.ENOSPC, f"No space left on device: {free:,} bytes free, checkpoint step {step} needs "
                          f"about {need:,}", str(self.step_dir(step)))

    def verify_files(self, step: int) -> None:
        """Check every file of ``step`` against its ``files.sha256.json`` before Orbax reads any:
        a damaged or missing file is refused by name, with no read of the step left in flight. A
        step without the manifest (written before it existed, or killed between Orbax's save and
        the manifest) is read as it is, its arrays still checked against their checksums."""
        step = int(step)
        step_dir = self.step_dir(step)
        manifest = step_dir / FILES_MANIFEST
        if step in self._verified or not manifest.is_file():
            return
        fix = "delete that folder (an earlier step, if any, is used, else the agent is trained again)"
        try:
            want = json.loads(manifest.read_text())
            if not isinstance(want, dict) or not all(isinstance(v, str) for v in want.values()):
                raise ValueError("not a mapping of file names to digests")
        except (OSError, UnicodeDecodeError, ValueError) as err:
            raise CheckpointError(f"{manifest} cannot be read ({type(err).__name__}: {err}): the checkpoint is "
                                  f"damaged; {fix} ({step_dir})") from None
        for name, digest in sorted(want.items()):
            path = step_dir / name
            if not path.is_file():
                raise CheckpointError(f"file {name} of checkpoint step {step} is missing in {step_dir}: {fix}")
            if file_sha256(path) != digest:
                raise CheckpointError(f"file {name} of checkpoint step {step} does not match the SHA-256 written "
                                      f"when it was saved, in {step_dir}: it is damaged; {fix}")
        self._verified.add(step)

    def _restore(self, step: int, **items):
        """Orbax's restore after ``verify_files``; any failure to read becomes one
        ``CheckpointError`` naming the step."""
        self.verify_files(step)
        if not (self.step_dir(step) / FILES_MANIFEST).is_file():
            # Only Orbax finds a damaged file of a step without the manifest, and the reads it leaves
            # in flight can fail while it raises, before the except below runs (seen in the tests).
            quiet_failed_restore()
        try:
            return self._orbax_restore(step, **items)
        except Exception as err:  # noqa: BLE001 - Orbax and TensorStore raise many types
            quiet_failed_restore()
            detail = " ".join(str(err).split())[:300]
            raise CheckpointError(
                f"checkpoint step {step} cannot be read ({type(err).__name__}: {detail}) in {self.step_dir(step)}: "
                f"it is damaged; delete that folder (an earlier step, if any, is used, else the agent is trained again)"
            ) from None

    def _orbax_restore(self, step: int, **items):
        return self.manager.restore(step, args=ocp.args.Composite(**items))

    def read_meta(self, step: int | None = None) -> dict:
        step = self.latest_step() if step is None else step
        return dict(self._restore(step, meta=ocp.args.JsonRestore())["meta"])

    def read_stats(self, step: int | None = None) -> dict:
        """The normalisation statistics of ``step`` alone (no train state: cheap)."""
        step = self.latest_step() if step is None else step
        return {k: np.asarray(v) for k, v in self._restore(step, stats=ocp.args.StandardRestore())["stats"].items()}

    def restore(self, abstract_state: Any, step: int | None = None):
        """(state, stats, meta) of ``step`` (default: the latest), shaped like ``abstract_state``,
        checked against the checksums saved with it."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise CheckpointError(f"no checkpoint in {self.directory}: train the agent first")
        restored = self._restore(step, state=ocp.args.StandardRestore(abstract_state),
                                 stats=ocp.args.StandardRestore(), meta=ocp.args.JsonRestore())
        stats = {k: np.asarray(v) for k, v in restored["stats"].items()}
        meta = dict(restored["meta"])
        saved = meta.pop("checksums", None) or {}  # checkpoints older than the checksums have none
        for item, tree in (("state", restored["state"]), ("stats", stats)):
            want, got = saved.get(item), array_checksums(tree)
            if want is None or got is None:
                continue
            bad = sorted(k for k in set(want) | set(got) if want.get(k) != got.get(k))
            if bad:
                raise CheckpointError(
                    f"array {item}{bad[0]} of checkpoint step {step} does not match its checksum in "
                    f"{self.step_dir(step)}: the files are damaged; delete that folder (an earlier step, if any, "
                    "is used, else the agent is trained again)"
                )
        return restored["state"], stats, meta

    def close(self) -> None:
        self.manager.close()


def run_meta(model_cfg: ModelConfig, train_cfg: TrainConfig, seeds, extra: Mapping[str, Any] | None = None) -> dict:
    return {"model_config": to_dict(model_cfg), "train_config": to_dict(train_cfg),
            "seeds": [int(s) for s in seeds], **(extra or {})}
