"""TensorBoard event files for training and evaluation, written with ``tensorboardX`` (no
TensorFlow), so ``tensorboard --logdir runs/<run>/tensorboard`` shows every agent of a run.

Each agent gets one TensorBoard run per seed, named ``<agent>/seed_<s>`` (the agent's name, e.g.
``rq1-pool_hf``, without its key), so the seeds of an agent are curves side by side:

    runs/<run>/tensorboard/<agent>/seed_<s>/events.out.tfevents.*
        train/loss, train/grad_norm, train/lr, train/steps_per_s    every train chunk
        eval/<task set>/<teacher>/<metric>                          each evaluation, at the
                                                                    agent's train step (its last
                                                                    one, and with --eval-every N
                                                                    every N steps)
        hyperparameters (the HParams plugin's session start info)   the agent, its seed, its
                                                                    data and its model and train
                                                                    configurations, so the HParams
                                                                    view puts agents side by side

A second agent of the same name in a run (another configuration: another key) gets the agent
directory's full name instead. An agent trained outside a run's ``agents/`` folder keeps its
runs in ``<agent_dir>/tensorboard/seed_<s>``.

Only process 0 of a multi-process run writes (every process trains and evaluates the same thing).
``read_scalars`` reads an event file back without TensorBoard (the TFRecord framing, CRCs
checked), for tests and quick looks.
"""
from __future__ import annotations

import dataclasses
import json
import struct
import sys
import uuid
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

SUBDIR = "tensorboard"
OWNER_FILE = "agent.txt"  # in <run>/tensorboard/<agent>/: the agent directory whose runs these are
EVAL_METRICS = ("success", "return", "path_weighted_return", "length")
# Dataset metadata worth a column in the HParams view (the rest is in the agent's checkpoints).
DATA_HPARAMS = ("env", "task_set", "language_setting", "combine", "train_silence", "part_drop", "word_noise",
                "mix_parts", "pool_styles")


def enabled(args) -> bool:
    """Whether a command's arguments leave TensorBoard on (``--no-tensorboard`` turns it off)."""
    return not getattr(args, "no_tensorboard", False)


def _is_writer_process() -> bool:
    if "jax" not in sys.modules:  # nothing started JAX, so there is one process
        return True
    import jax

    return jax.process_index() == 0


def board_dir(agent_dir: str | Path) -> Path:
    """Where an agent's TensorBoard runs go (module docstring): ``<run>/tensorboard/<agent>`` for
    an agent of a run (``<run>/agents/<agent>-<key>``), else ``<agent_dir>/tensorboard``."""
    agent_dir = Path(agent_dir)
    if agent_dir.parent.name != "agents" or "-" not in agent_dir.name:
        return agent_dir / SUBDIR
    root = agent_dir.parent.parent / SUBDIR
    short = root / agent_dir.name.rsplit("-", 1)[0]
    owner = short / OWNER_FILE
    if not owner.is_file():
        short.mkdir(parents=True, exist_ok=True)
        owner.write_text(agent_dir.name + "\n")
    return short if owner.read_text().strip() == agent_dir.name else root / agent_dir.name


def seed_dir(agent_dir: str | Path, seed: int) -> Path:
    return board_dir(agent_dir) / f"seed_{int(seed)}"


def hparams(model_cfg, train_cfg, dataset_meta: Mapping[str, Any], agent: str) -> dict[str, Any]:
    """An agent's hyperparameters as the HParams plugin takes them (str, float, int or bool):
    ``agent``, ``data/<key>`` (``DATA_HPARAMS``), ``model/<field>``, ``train/<field>``."""
    out: dict[str, Any] = {"agent": agent}
    parts = [("data", {k: dataset_meta.get(k) for k in DATA_HPARAMS if k in dataset_meta}),
             ("model", dataclasses.asdict(model_cfg)), ("train", dataclasses.asdict(train_cfg))]
    for prefix, values in parts:
        for key, value in values.items():
            if value is None:
                continue
            if not isinstance(value, (str, bool, int, float)):
                value = json.dumps(value, default=str)
            out[f"{prefix}/{key}"] = value
    return out


def _write_hparams(writer, values: Mapping[str, Any]) -> None:
    """The HParams plugin's session start info for ``values`` in ``writer``'s run. No experiment
    summary: the plugin then takes the hyperparameters from every run's session and the metrics
    from every scalar the runs hold, evaluations written later included."""
    _, session_start, _ = _tensorboardx().summary.hparams(dict(values), {})
    writer._get_file_writer().add_summary(session_start)


def _tensorboardx():
    """``tensorboardX``, imported without PyTorch where PyTorch is not loaded yet.

    tensorboardX's package ``__init__`` imports torch when it is installed (3.3 s of a 7 s process
    start, measured with ``python -X importtime``) only to accept torch tensors as values; this
    module logs Python floats, so the import is hidden from it while it loads.
    """
    if "tensorboardX" in sys.modules or "torch" in sys.modules:
        import tensorboardX
        return tensorboardX
    sys.modules["torch"] = None  # makes `import torch` raise ImportError, which tensorboardX handles
    try:
        import tensorboardX
    finally:
        del sys.modules["torch"]
    return tensorboardX


def _writer(log_dir: Path):
    SummaryWriter = _tensorboardx().SummaryWriter

    log_dir.mkdir(parents=True, exist_ok=True)
    # flush_secs: a long chunk's curve shows up without waiting for the default two minutes. The
    # suffix: a file is named by the second it was opened in, and a second writer of the same run
    # in that second (an evaluation, then the next training slice of --eval-every) would replace it.
    return SummaryWriter(logdir=str(log_dir), flush_secs=10, filename_suffix=f".{uuid.uuid4().hex[:8]}")


class TrainLog:
    """One writer per seed; ``log`` one train chunk's metrics, ``flush`` at each checkpoint.

    With ``enabled=False`` (or on a process other than 0) every method does nothing.
    """

    def __init__(self, agent_dir: str | Path, seeds: Sequence[int], enabled: bool = True,
                 hparams: Mapping[str, Any] | None = None):
        self.seeds = [int(s) for s in seeds]
        self.writers = ([_writer(seed_dir(agent_dir, s)) for s in self.seeds]
                        if enabled and _is_writer_process() else [])
        if hparams is not None:
            for seed, writer in zip(self.seeds, self.writers):
                _write_hparams(writer, {**hparams, "seed": seed})

    def log(self, step: int, loss: Sequence[float], grad_norm: Sequence[float], lr: float,
            steps_per_s: float) -> None:
        """Scalars at train ``step``: ``loss`` and ``grad_norm`` per seed [S], shared lr and speed."""
        for i, writer in enumerate(self.writers):
            writer.add_scalar("train/loss", float(loss[i]), step)
            writer.add_scalar("train/grad_norm", float(grad_norm[i]), step)
            writer.add_scalar("train/lr", float(lr), step)
            writer.add_scalar("train/steps_per_s", float(steps_per_s), step)

    def flush(self) -> None:
        for writer in self.writers:
            writer.flush()

    def close(self) -> None:
        for writer in self.writers:
            writer.close()
        self.writers = []


def evaluation_tag(task_set: str, teacher: str, options: Mapping[str, Any] | None = None) -> str:
    """``eval/<task set>/<teacher>`` with the teacher's options, e.g. ``eval/rq1/frequency-p0.2``
    (TensorBoard tags keep only letters, digits, ``_ - . /``; tensorboardX turns the rest into ``_``)."""
    label = teacher + "".join(f"-{k}{v}" for k, v in sorted((options or {}).items()))
    return f"eval/{task_set}/{label}"


def log_evaluation(agent_dir: str | Path, result: Mapping[str, Any], seeds: Sequence[int], step: int,
                   enabled: bool = True) -> None:
    """Each seed's mean success, return, path-weighted return and length of one evaluation.

    ``result`` is what ``experiments.run_directory.RunDirectory.evaluation`` returns (its
    ``per_agent`` rows are in the order of ``seeds``); ``step`` is the agent's number of train steps.
    """
    if not enabled or not _is_writer_process():
        return
    prefix = evaluation_tag(result["task_set"], result["teacher"], result.get("teacher_options"))
    for row in result["per_agent"]:
        writer = _writer(seed_dir(agent_dir, seeds[int(row["agent"])]))
        try:
            for metric in EVAL_METRICS:
                value = row.get(metric)
                if value is not None and np.isfinite(value):
                    writer.add_scalar(f"{prefix}/{metric}", float(value), int(step))
        finally:
            writer.close()


# ---------------------------------------------------------------------------------------------
# Reading back


def _records(path: Path) -> Iterator[bytes]:
    """The records of a TFRecord file: u64 length, u32 masked CRC of it, data, u32 masked CRC."""
    _tensorboardx()
    from tensorboardX.record_writer import masked_crc32c

    data = Path(path).read_bytes()
    at = 0
    while at < len(data):
        if at + 12 > len(data):
            raise ValueError(f"{path}: truncated record header at byte {at}")
        header = data[at:at + 8]
        (length,) = struct.unpack("<Q", header)
        (header_crc,) = struct.unpack("<I", data[at + 8:at + 12])
        if header_crc != masked_crc32c(header):
            raise ValueError(f"{path}: bad length CRC at byte {at}")
        body = data[at + 12:at + 12 + length]
        if len(body) != length or at + 16 + length > len(data):
            raise ValueError(f"{path}: truncated record at byte {at}")
        (body_crc,) = struct.unpack("<I", data[at + 12 + length:at + 16 + length])
        if body_crc != masked_crc32c(body):
            raise ValueError(f"{path}: bad data CRC at byte {at}")
        yield body
        at += 16 + length


def read_scalars(path: str | Path) -> list[tuple[str, int, float]]:
    """(tag, step, value) of every scalar in one event file, or in every event file under a
    directory, in file order."""
    _tensorboardx()
    from tensorboardX.proto import event_pb2

    path = Path(path)
    files = sorted(path.rglob("events.out.tfevents.*")) if path.is_dir() else [path]
    out = []
    for file in files:
        for record in _records(file):
            event = event_pb2.Event.FromString(record)
            if event.HasField("summary"):
                out += [(v.tag, int(event.step), float(v.simple_value)) for v in event.summary.value
                        if v.HasField("simple_value")]
    return out


__all__ = ["SUBDIR", "TrainLog", "board_dir", "enabled", "evaluation_tag", "hparams", "log_evaluation", "read_scalars",
           "seed_dir"]
