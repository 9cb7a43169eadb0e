"""TensorBoard event files: training writes each seed's loss, learning rate and speed, every
evaluation its success and return; the files read back (TFRecord framing and CRCs checked) to
the numbers in metrics.jsonl and the evaluation's results. (The default suite also checks the
event files of the experiments' shared toy run, in test_experiments.py.)"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import random_dataset
from ltdt_jax import tblog
from ltdt_jax.config import ModelConfig, TrainConfig
from ltdt_jax.train import train

MODEL = ModelConfig(state_shape=(3,), action_heads=(4,), lang_dim=8, embed_dim=16, n_layers=1,
                    n_heads=1, context_len=3, max_timestep=16, dropout=0.1)
TRAIN = TrainConfig(batch_size=8, learning_rate=3e-3, warmup_steps=4, num_steps=20, steps_per_call=5,
                    checkpoint_every=10)


def event_files(directory):
    files = sorted(directory.rglob("events.out.tfevents.*"))
    assert files, f"no event file under {directory}"
    assert all(f.stat().st_size > 0 for f in files), "an event file is empty"
    return files


def test_training_writes_loss_lr_and_speed_per_seed(tmp_path):
    train(MODEL, TRAIN, random_dataset(), tmp_path, seeds=(0, 3), progress=False)
    logged = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    for seed in (0, 3):
        event_files(tblog.seed_dir(tmp_path, seed))
        scalars = tblog.read_scalars(tblog.seed_dir(tmp_path, seed))
        by_tag = {}
        for tag, step, value in scalars:
            by_tag.setdefault(tag, []).append((step, value))
        assert set(by_tag) == {"train/loss", "train/grad_norm", "train/lr", "train/steps_per_s"}
        mine = [row for row in logged if row["seed"] == seed]
        assert [s for s, _ in by_tag["train/loss"]] == [row["step"] for row in mine] == [5, 10, 15, 20]
        np.testing.assert_allclose([v for _, v in by_tag["train/loss"]], [row["loss"] for row in mine], rtol=1e-6)
        np.testing.assert_allclose([v for _, v in by_tag["train/lr"]], [row["lr"] for row in mine], rtol=1e-6)
        assert all(v > 0 for _, v in by_tag["train/steps_per_s"])


def test_tensorboard_off_writes_no_event_file(tmp_path):
    train(MODEL, TRAIN, random_dataset(), tmp_path, seeds=(0, 3), progress=False, tensorboard=False)
    assert (tmp_path / "metrics.jsonl").is_file()
    assert not (tmp_path / tblog.SUBDIR).exists()


def test_evaluation_scalars_per_seed(tmp_path):
    result = {"task_set": "rq1", "teacher": "frequency", "teacher_options": {"p": 0.2},
              "per_agent": [{"agent": 0, "success": 0.5, "return": 0.75, "path_weighted_return": float("nan"), "length": 7.0},
                            {"agent": 1, "success": 1.0, "return": 1.5, "path_weighted_return": 1.2, "length": 4.0}]}
    tblog.log_evaluation(tmp_path, result, seeds=[4, 9], step=300)
    event_files(tmp_path)
    prefix = "eval/rq1/frequency-p0.2"
    assert sorted(tblog.read_scalars(tblog.seed_dir(tmp_path, 4))) == sorted([
        (f"{prefix}/success", 300, 0.5), (f"{prefix}/return", 300, 0.75), (f"{prefix}/length", 300, 7.0)])
    assert (f"{prefix}/path_weighted_return", 300, pytest.approx(1.2)) in tblog.read_scalars(tblog.seed_dir(tmp_path, 9))


def test_damaged_event_file_is_refused(tmp_path):
    tblog.log_evaluation(tmp_path, {"task_set": "a", "teacher": "none", "per_agent": [{"agent": 0, "success": 1.0}]},
                         seeds=[0], step=1)
    (file,) = event_files(tmp_path)
    data = bytearray(file.read_bytes())
    data[-6] ^= 0xFF
    file.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="CRC"):
        tblog.read_scalars(file)


@pytest.mark.slow
def test_experiment_logs_training_and_evaluation(tmp_path):
    from experiments import rq1

    fast = ["--env", "toy", "--no-progress", "--train-steps", "40", "--eval-episodes", "4", "--trajectories", "20",
            "--seeds", "0", "1", "--settings", "pool_hf"]
    rq1.run([*fast, "--run-dir", str(tmp_path / "on")])
    (agent,) = (tmp_path / "on" / "agents").iterdir()
    results = json.loads((tmp_path / "on" / "results.json").read_text())
    for seed in (0, 1):
        event_files(tblog.seed_dir(agent, seed))
        scalars = {(tag, step): value for tag, step, value in tblog.read_scalars(tblog.seed_dir(agent, seed))}
        assert ("train/loss", 40) in scalars
        episodes = [e for e in results["episodes"] if e["agent"] == seed]
        success = np.mean([e["success"] for e in episodes])
        assert scalars[("eval/rq1/simulated-human/success", 40)] == pytest.approx(success)
        assert ("eval/rq1/simulated-human/return", 40) in scalars
    rq1.run([*fast, "--run-dir", str(tmp_path / "off"), "--no-tensorboard"])
    assert not list((tmp_path / "off").rglob("events.out.tfevents.*"))


def test_writing_events_does_not_load_pytorch(tmp_path):
    """tensorboardX would import torch (seconds of every command's start) only to accept tensors."""
    code = ("import sys; from ltdt_jax import tblog; log = tblog.TrainLog(sys.argv[1], [0]); "
            "log.log(1, [0.5], [1.0], 1e-3, 2.0); log.close(); "
            "assert 'torch' not in sys.modules, 'torch was imported'; "
            "assert tblog.read_scalars(sys.argv[1])[0][:2] == ('train/loss', 1)")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1])))
    assert out.returncode == 0, out.stderr


def _tensorboard_view(logdir):
    """What TensorBoard's own reader makes of a log directory: {run: (hparams, scalar tags)}."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.plugin_event_multiplexer import EventMultiplexer
    from tensorboard.plugins.hparams import metadata as hp_metadata

    mux = EventMultiplexer()
    mux.AddRunsFromDirectory(str(logdir))
    mux.Reload()
    content = mux.PluginRunToTagToContent(hp_metadata.PLUGIN_NAME)
    view = {}
    for run in mux.Runs():
        hparams = {}
        for tag, raw in content.get(run, {}).items():
            if tag == hp_metadata.SESSION_START_INFO_TAG:
                info = hp_metadata.parse_session_start_info_plugin_data(raw)
                for key, value in info.hparams.items():
                    kind = value.WhichOneof("kind")
                    hparams[key] = getattr(value, kind)
        view[run] = (hparams, set(mux.GetAccumulator(run).Tags()["tensors"]))
    return view


def test_tensorboard_reads_short_run_names_and_hyperparameters(tmp_path):
    """An agent of a run logs under <run>/tensorboard/<agent>/seed_<n>, which TensorBoard shows as
    the run <agent>/seed_<n>, with the agent's hyperparameters in the HParams plugin's format."""
    agent_dir = tmp_path / "run" / "agents" / "rq1-pool_hf-0123456789ab"
    dataset = random_dataset()
    dataset.meta.update(language_setting="pool_hf", task_set="rq1")
    train(MODEL, TRAIN, dataset, agent_dir, seeds=(0, 3), progress=False, extra_meta={"agent": "rq1-pool_hf"})
    assert tblog.seed_dir(agent_dir, 3) == tmp_path / "run" / "tensorboard" / "rq1-pool_hf" / "seed_3"
    view = _tensorboard_view(tmp_path / "run" / "tensorboard")
    assert set(view) == {"rq1-pool_hf/seed_0", "rq1-pool_hf/seed_3"}
    for seed in (0, 3):
        hparams, tags = view[f"rq1-pool_hf/seed_{seed}"]
        assert hparams["agent"] == "rq1-pool_hf" and hparams["seed"] == seed
        assert hparams["data/language_setting"] == "pool_hf" and hparams["data/task_set"] == "rq1"
        assert hparams["train/learning_rate"] == pytest.approx(TRAIN.learning_rate)
        assert hparams["model/embed_dim"] == MODEL.embed_dim and hparams["model/state_shape"] == "[3]"
        assert {"train/loss", "train/lr"} <= tags
    # Another configuration of the same agent (another key) keeps its own runs.
    other = agent_dir.with_name("rq1-pool_hf-ba9876543210")
    assert tblog.seed_dir(other, 0) == tmp_path / "run" / "tensorboard" / other.name / "seed_0"
    assert tblog.seed_dir(agent_dir, 0).parent.name == "rq1-pool_hf"


@pytest.mark.slow
def test_eval_every_logs_evaluations_during_training_and_changes_no_result(tmp_path):
    from experiments import rq1

    fast = ["--env", "toy", "--no-progress", "--train-steps", "40", "--eval-episodes", "4", "--trajectories", "20",
            "--seeds", "0", "--settings", "pool_hf"]
    rq1.run([*fast, "--run-dir", str(tmp_path / "every"), "--eval-every", "15"])
    rq1.run([*fast, "--run-dir", str(tmp_path / "plain")])
    rows = [json.loads((tmp_path / d / "results.json").read_text())["rows"] for d in ("every", "plain")]
    assert rows[0] == rows[1]
    view = _tensorboard_view(tmp_path / "every" / "tensorboard")
    assert set(view) == {"rq1-pool_hf/seed_0"}
    scalars = tblog.read_scalars(tmp_path / "every" / "tensorboard")
    steps = sorted(step for tag, step, _ in scalars if tag == "eval/rq1/simulated-human/success")
    assert steps == [15, 30, 40]
    assert not [s for tag, s, _ in tblog.read_scalars(tmp_path / "plain" / "tensorboard")
                if tag.startswith("eval/") and s != 40]
