"""--eval-snap: feedback snapped onto the sentences an agent trained on (ltdt_jax/snap.py)."""
import json

import numpy as np
import pytest

from experiments import rq1
from ltdt_jax.snap import SnappedEncoder, snap, training_bank

BANK = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]], np.float32)


def test_snap_takes_the_nearest_rows_by_cosine_and_averages_k():
    q = np.array([[0.9, 0.1, 0.0], [0.0, 0.2, 5.0], [2.0, 2.1, 0.0]], np.float32)  # scale does not matter
    np.testing.assert_array_equal(snap(q, BANK, 1), BANK[[0, 2, 3]])
    np.testing.assert_allclose(snap(q[:1], BANK, 2), [BANK[[0, 3]].mean(0)])
    np.testing.assert_allclose(snap(q[:1], BANK, 99), [BANK.mean(0)])  # k beyond the bank: all of it
    with pytest.raises(ValueError, match="at least one"):
        snap(q, BANK, 0)


def test_training_bank_drops_each_tables_silence_row_and_repeats():
    a = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)  # silence at row 0
    b = np.array([[1, 0, 0], [7, 7, 7], [0, 0, 1]], np.float32)  # silence at row 1
    bank = training_bank([a, b], [0, 1])
    assert sorted(map(tuple, bank)) == [(0, 0, 1), (0, 1, 0), (1, 0, 0)]


class _Encoder:
    dim = 3

    def encode(self, texts):
        return np.array([[len(t), 1.0, 0.0] if t else [0.0, 0.0, 0.0] for t in texts], np.float32)

    def encode_parts(self, parts, combine="join"):
        return self.encode([" ".join(p for p in pair if p) for pair in parts])


def test_snapped_encoder_moves_only_spoken_feedback():
    enc = SnappedEncoder(_Encoder(), BANK, 1)
    out = enc.encode_parts([("", ""), ("good", ""), ("", "go left now")])
    np.testing.assert_array_equal(out[0], [0, 0, 0])  # silence kept
    assert all(any((row == b).all() for b in BANK) for row in out[1:])  # spoken: a training row
    np.testing.assert_array_equal(enc.encode(["good"]), _Encoder().encode(["good"]))  # tasks untouched
    assert enc.dim == 3
    np.testing.assert_array_equal(SnappedEncoder(_Encoder(), np.zeros((0, 3)), 1).encode_parts([("a", "")]),
                                  _Encoder().encode(["a"]))  # nothing trained on (no language): unchanged


def test_eval_snap_must_not_be_negative(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        rq1.main(["--env", "toy", "--run-dir", str(tmp_path / "run"), "--eval-snap", "-1"])
    assert exit_.value.code == 2 and "--eval-snap" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


FAST = ["--no-progress", "--train-steps", "30", "--eval-episodes", "4", "--trajectories", "30", "--seeds", "0"]


@pytest.mark.slow  # two toy rq1 runs
def test_rq1_eval_snap_evaluates_again_and_says_so(tmp_path, monkeypatch):
    import ltdt_jax.evaluate

    argv = ["--env", "toy", "--run-dir", str(tmp_path), "--settings", "none", "pool_hf", *FAST]
    rq1.run(argv)
    assert json.loads((tmp_path / "results.json").read_text())["eval_snap"] == 0
    real, encoders = ltdt_jax.evaluate.evaluate, []
    monkeypatch.setattr(ltdt_jax.evaluate, "evaluate", lambda *a, **k: (encoders.append(a[3]), real(*a, **k))[1])
    rq1.run([*argv, "--eval-snap", "3"])
    assert [type(e).__name__ for e in encoders] == ["SnappedEncoder"] * 2  # both agents evaluated again
    pool_bank = encoders[1].bank
    assert encoders[0].bank.shape[0] == 0 and pool_bank.shape[0] > 10  # none trained on silence only
    assert json.loads((tmp_path / "results.json").read_text())["eval_snap"] == 3
    assert len(list((tmp_path / "eval").glob("*.json"))) == 4
