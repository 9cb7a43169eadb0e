"""The evaluation side of a checkpoint: a trained agent read back (``load_agent``) with its
configs and normalisation statistics, its parameters refused when not finite, and the older
statistics that read a constant feature's std as 1. Writing and checking the checkpoint files
is ``ltdt_jax.checkpoint``; the shapes a restore fills come from ``ltdt_jax.train_step``.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import jax
import numpy as np

from ltdt_jax.checkpoint import Checkpointer, check_checkpoint_folder
from ltdt_jax.config import model_config_from_dict, train_config_from_dict
from ltdt_jax.data import stored_std
from ltdt_jax.errors import CheckpointError
from ltdt_jax.train_step import abstract_train_state


def load_agent(checkpoint_dir: str | os.PathLike, step: int | None = None):
    """Everything evaluation needs from a run's checkpoint directory.

    Returns ``(model_cfg, train_cfg, params, stats, meta)``; ``params`` is stacked over the run's
    seeds (leading axis S).
    """
    check_checkpoint_folder(Path(checkpoint_dir).absolute())
    ckpt = Checkpointer(checkpoint_dir)
    try:
        step = ckpt.latest_step() if step is None else step
        meta = ckpt.read_meta(step)
        try:
            model_cfg = model_config_from_dict(meta["model_config"])
            train_cfg = train_config_from_dict(meta["train_config"])
            num_seeds = len(meta["seeds"])
        except (KeyError, TypeError, ValueError) as err:
            raise CheckpointError(f"the configs of checkpoint step {step} cannot be read ({type(err).__name__}: "
                                  f"{err}) in {ckpt.step_dir(step)}: delete that folder") from None
        state, stats, meta = ckpt.restore(abstract_train_state(model_cfg, train_cfg, num_seeds), step)
    finally:
        ckpt.close()
    params = jax.device_get(state["params"])
    check_finite(params, meta, ckpt.step_dir(step))
    if reads_constant_std_as_one(stats):  # an older checkpoint's (data.stored_std); the weights are the same
        stats, meta = dict(stats, std=stored_std(stats["std"])), dict(meta, constant_std_read_as_one=True)
    return model_cfg, train_cfg, params, stats, meta


def reads_constant_std_as_one(stats: Mapping[str, np.ndarray]) -> bool:
    """Whether these saved statistics hold a constant feature's old std of 1e-6, which
    ``load_agent`` reads as 1 (checkpoints written before ``data.safe_std``)."""
    return "std" in stats and not np.array_equal(stored_std(stats["std"]), stats["std"])


def checkpoint_reads_constant_std_as_one(checkpoint_dir: str | os.PathLike) -> bool:
    """``reads_constant_std_as_one`` of a run's latest checkpoint, reading its statistics only
    (False where there is no checkpoint: ``load_agent`` then says so when it is asked)."""
    if not Path(checkpoint_dir).is_dir():
        return False
    ckpt = Checkpointer(checkpoint_dir)
    try:
        step = ckpt.latest_step()
        return step is not None and reads_constant_std_as_one(ckpt.read_stats(step))
    finally:
        ckpt.close()


def check_finite(params: Any, meta: Mapping[str, Any], where: Path) -> None:
    """Refuse seed-stacked parameters that hold NaN or infinity, naming the agent and the seed."""
    seeds = meta.get("seeds", [])
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        leaf = np.asarray(leaf)
        if not np.issubdtype(leaf.dtype, np.floating):
            continue
        finite = np.isfinite(leaf.reshape(leaf.shape[0], -1)).all(axis=1)
        if not finite.all():
            i = int(np.argmin(finite))
            seed = seeds[i] if i < len(seeds) else i
            agent_dir = where.parent.parent
            # The agent's whole folder only where it is one that training wrote (<agent>/checkpoints/<step>).
            ours = where.parent.name == "checkpoints" and (agent_dir / "metrics.jsonl").is_file()
            fix = (f"delete {agent_dir} to train the agent again" if ours else
                   "delete that step folder (an earlier step, if any, is used)")
            raise CheckpointError(
                f"non-finite parameters ({jax.tree_util.keystr(path)}) for seed {seed} of agent "
                f"{meta.get('agent', agent_dir.name)} in {where}: the checkpoint is damaged or training "
                f"diverged; {fix}"
            )
