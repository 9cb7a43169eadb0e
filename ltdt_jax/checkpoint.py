"""Orbax checkpoints of a training run: the train state, the normalisation statistics and the
configs together, so that evaluation needs nothing but the checkpoint directory.

Orbax writes each step into a temporary directory and renames it when complete, so a run killed
mid-save keeps its previous checkpoint.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import jax
import numpy as np
import orbax.checkpoint as ocp

from ltdt_jax.config import ModelConfig, TrainConfig, model_config_from_dict, to_dict, train_config_from_dict


class Checkpointer:
    """A thin wrapper over ``ocp.CheckpointManager`` with items ``state``, ``stats``, ``meta``."""

    def __init__(self, directory: str | os.PathLike, max_to_keep: int = 3):
        self.directory = Path(directory).absolute()
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
        self.manager = ocp.CheckpointManager(self.directory, options=options)

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def save(self, step: int, state: Any, stats: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
        self.manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state),
                stats=ocp.args.StandardSave({k: np.asarray(v) for k, v in stats.items()}),
                meta=ocp.args.JsonSave(dict(meta)),
            ),
        )
        self.manager.wait_until_finished()

    def read_meta(self, step: int | None = None) -> dict:
        step = self.latest_step() if step is None else step
        restored = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
        return dict(restored["meta"])

    def restore(self, abstract_state: Any, step: int | None = None):
        """(state, stats, meta) of ``step`` (default: the latest), shaped like ``abstract_state``."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        restored = self.manager.restore(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(abstract_state),
                stats=ocp.args.StandardRestore(),
                meta=ocp.args.JsonRestore(),
            ),
        )
        stats = {k: np.asarray(v) for k, v in restored["stats"].items()}
        return restored["state"], stats, dict(restored["meta"])

    def close(self) -> None:
        self.manager.close()


def run_meta(model_cfg: ModelConfig, train_cfg: TrainConfig, seeds, extra: Mapping[str, Any] | None = None) -> dict:
    return {"model_config": to_dict(model_cfg), "train_config": to_dict(train_cfg),
            "seeds": [int(s) for s in seeds], **(extra or {})}


def load_agent(checkpoint_dir: str | os.PathLike, step: int | None = None):
    """Everything evaluation needs from a run's checkpoint directory.

    Returns ``(model_cfg, train_cfg, params, stats, meta)``; ``params`` is stacked over the run's
    seeds (leading axis S).
    """
    from ltdt_jax.train import abstract_train_state  # local import: train imports this module

    ckpt = Checkpointer(checkpoint_dir)
    try:
        if ckpt.latest_step() is None:
            raise FileNotFoundError(
                f"no checkpoint in {ckpt.directory}; train an agent first (it writes <run>/checkpoints)"
            )
        meta = ckpt.read_meta(step)
        model_cfg = model_config_from_dict(meta["model_config"])
        train_cfg = train_config_from_dict(meta["train_config"])
        abstract = abstract_train_state(model_cfg, train_cfg, len(meta["seeds"]))
        state, stats, meta = ckpt.restore(abstract, step)
    finally:
        ckpt.close()
    return model_cfg, train_cfg, jax.device_get(state["params"]), stats, meta
