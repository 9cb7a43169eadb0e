"""The sentence encoder and its cache: the real MiniLM model (loaded once) and a counting fake."""
from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ltdt_jax.embedding import DEFAULT_MODEL, SentenceEncoder, resolve_model
from ltdt_jax.embedding_cache import EmbeddingCache, EmbeddingCacheError, default_cache_dir


class FakeModel:
    """A deterministic stand-in: a sentence's vector is drawn from a seed made of its bytes."""

    dim = 8

    def __init__(self):
        self.batches: list[list[str]] = []

    def get_sentence_embedding_dimension(self):
        return self.dim

    def encode(self, batch, **kwargs):
        self.batches.append(list(batch))
        self.pass_sizes = getattr(self, "pass_sizes", []) + [kwargs["batch_size"]]
        return np.stack([self.vector(t) for t in batch])

    @classmethod
    def vector(cls, text):
        seed = int.from_bytes(text.encode("utf-8")[:16].ljust(16, b"\0"), "little") + len(text)
        return np.random.default_rng(seed).standard_normal(cls.dim).astype(np.float32)


class FakeEncoder(SentenceEncoder):
    """The real encoder with the model load replaced, to count what reaches the model."""

    def _load_model(self):
        self.fake = FakeModel()
        return self.fake


def test_default_cache_location(monkeypatch, tmp_path):
    monkeypatch.setenv("LTDT_CACHE_DIR", str(tmp_path / "c"))
    assert default_cache_dir() == tmp_path / "c"
    assert SentenceEncoder(model=DEFAULT_MODEL).cache.path == str(tmp_path / "c" / "embeddings.sqlite")
    monkeypatch.delenv("LTDT_CACHE_DIR")
    assert default_cache_dir() == Path.home() / ".cache" / "ltdt_jax"


def test_model_ids(tmp_path):
    target, model_id = resolve_model(DEFAULT_MODEL)
    assert os.path.isdir(target) and model_id == "sentence-transformers/all-MiniLM-L6-v2"
    assert resolve_model("sentence-transformers/all-MiniLM-L6-v2")[1] == model_id
    assert resolve_model("paraphrase-TinyBERT-L6-v2")[1] == "sentence-transformers/paraphrase-TinyBERT-L6-v2"
    folder = tmp_path / "my-model"
    folder.mkdir()
    (folder / "config.json").write_text('{"hidden_size": 8}')
    first = resolve_model(folder)[1]
    assert first.startswith("my-model@")
    (folder / "config.json").write_text('{"hidden_size": 16}')
    assert resolve_model(folder)[1] != first  # a changed model gets a new cache id
    with pytest.raises(ValueError, match="does not exist"):
        resolve_model(str(tmp_path / "nothing-here"))
    with pytest.raises(ValueError, match="neither modules.json nor config.json"):
        resolve_model(tmp_path)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="empty='nothing'"):
        SentenceEncoder(empty="nothing", cache_path=":memory:")
    encoder = FakeEncoder(cache_path=":memory:")
    with pytest.raises(TypeError, match="wrap a single one in a list"):
        encoder.encode("one sentence")
    with pytest.raises(TypeError, match=r"texts\[1\] is NoneType"):
        encoder.encode(["a", None])
    with pytest.raises(ValueError, match="model_batch_size must be a positive integer, got 0"):
        SentenceEncoder(model_batch_size=0, cache_path=":memory:")
    with pytest.raises(ValueError, match="combine='sum'"):
        encoder.encode_parts([("a", "b")], combine="sum")


def test_deduplicates_batches_and_caches(tmp_path):
    cache = tmp_path / "cache.sqlite"
    encoder = FakeEncoder(cache_path=cache, batch_size=3)
    texts = ["go left", "go right", "go left", "stop", "wait", "go up", "stop"]
    out = encoder.encode(texts)
    assert out.shape == (7, 8) and out.dtype == np.float32
    # unique, in order of length (each forward pass pads to a similar length), batched
    assert encoder.fake.batches == [["stop", "wait", "go up"], ["go left", "go right"]]
    assert encoder.fake.pass_sizes == [32, 32]  # sentences per forward pass: model_batch_size
    np.testing.assert_array_equal(out[0], out[2])
    np.testing.assert_array_equal(out[1], FakeModel.vector("go right"))
    # The same instance: answered from memory, no model call.
    encoder.encode(texts)
    assert encoder.model_calls == 2 and encoder.model_sentences == 5
    # A new instance (a new run) on the same file: answered from disk, the model never loads.
    again = FakeEncoder(cache_path=cache)
    np.testing.assert_array_equal(again.encode(texts), out)
    assert again._model is None and again.cache_hits == 5 and again.dim == 8
    # A new sentence is the only thing the model sees.
    again.encode(["go left", "jump"])
    assert again.fake.batches == [["jump"]]
    assert EmbeddingCache(cache).count(again.model_id) == 6


def test_cache_is_keyed_by_model(tmp_path):
    cache = tmp_path / "cache.sqlite"
    FakeEncoder(cache_path=cache).encode(["hello"])
    folder = tmp_path / "other-model"
    folder.mkdir()
    (folder / "modules.json").write_text("[]")
    other = FakeEncoder(model=folder, cache_path=cache)
    other.encode(["hello"])
    assert other.fake.batches == [["hello"]]  # another model id: a miss, not the first model's vector


def test_empty_sentence_both_ways(tmp_path):
    by_encoder = FakeEncoder(cache_path=tmp_path / "a.sqlite", empty="encoder")
    out = by_encoder.encode(["", "x", ""])
    np.testing.assert_array_equal(out[0], FakeModel.vector(""))
    assert np.abs(out[0]).sum() > 0 and by_encoder.fake.batches == [["", "x"]]
    by_zero = FakeEncoder(cache_path=tmp_path / "b.sqlite", empty="zero")
    out = by_zero.encode(["", "x"])
    assert not out[0].any() and out[1].any()
    assert by_zero.fake.batches == [["x"]]  # "" never reaches the model
    assert by_zero.metadata == {"model_id": by_zero.model_id, "dim": 8, "empty": "zero"}


def test_encode_parts(tmp_path):
    for empty in ("encoder", "zero"):
        encoder = FakeEncoder(cache_path=tmp_path / f"{empty}.sqlite", empty=empty)
        parts = [("Good move.", "Go up."), ("", "Go up."), ("Good move.", ""), ("", "")]
        joined = encoder.encode_parts(parts)
        np.testing.assert_array_equal(joined, encoder.encode(["Good move. Go up.", "Go up.", "Good move.", ""]))
        mean = encoder.encode_parts(parts, combine="mean")
        h, f, e = encoder.encode(["Good move.", "Go up.", ""])
        np.testing.assert_allclose(mean[0], (h + f) / 2, rtol=1e-6)
        np.testing.assert_array_equal(mean[1], f)
        np.testing.assert_array_equal(mean[2], h)
        np.testing.assert_array_equal(mean[3], e)  # both empty: the empty embedding
    assert encoder.encode_parts([], "mean").shape == (0, 8)


_WRITER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from ltdt_jax.embedding_cache import EmbeddingCache
    cache = EmbeddingCache(sys.argv[1])
    start = int(sys.argv[2])
    for batch in range(40):  # overlapping ranges: both processes write sentences 100..199
        items = [(f"sentence {i}", np.full(4, i, np.float32)) for i in range(start + 5 * batch, start + 5 * batch + 5)]
        cache.put("m", items)
        assert len(cache.get("m", [t for t, _ in items])) == 5
    """
)


def test_two_processes_write_one_cache(tmp_path):
    cache = tmp_path / "shared.sqlite"
    EmbeddingCache(cache).count()  # create the tables first, as an earlier run would have
    writers = [
        subprocess.Popen([sys.executable, "-c", _WRITER, str(cache), str(start)], stderr=subprocess.PIPE, text=True)
        for start in (0, 100)
    ]
    for writer in writers:
        assert writer.wait(timeout=60) == 0, writer.stderr.read()
    reader = EmbeddingCache(cache)
    assert reader.count("m") == 300
    got = reader.get("m", [f"sentence {i}" for i in range(300)])
    assert all(np.array_equal(got[f"sentence {i}"], np.full(4, i, np.float32)) for i in range(300))


def test_fully_cached_run_never_imports_torch(tmp_path):
    cache = tmp_path / "cache.sqlite"
    texts = ["Move up.", "You are doing well.", ""]
    expected = FakeEncoder(model=DEFAULT_MODEL, cache_path=cache).encode(texts)
    np.save(tmp_path / "expected.npy", expected)
    script = textwrap.dedent(
        f"""
        import sys
        import numpy as np
        from ltdt_jax.embedding import SentenceEncoder
        encoder = SentenceEncoder(cache_path={str(cache)!r})
        out = encoder.encode({texts!r})
        assert encoder.dim == 8 and encoder.model_calls == 0
        np.testing.assert_array_equal(out, np.load({str(tmp_path / "expected.npy")!r}))
        heavy = [m for m in ("torch", "sentence_transformers", "transformers", "jax") if m in sys.modules]
        assert not heavy, heavy
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


def damage_vector_bytes(cache: Path, text: str, size: int) -> None:
    """Overwrite the first ``size`` bytes of the stored vector of ``text`` in the cache file itself
    (SQLite's integrity check still says ok: a value changed, not a page's structure)."""
    conn = sqlite3.connect(cache)
    conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")  # every row in the main file
    (blob,) = conn.execute("SELECT vector FROM vectors WHERE text = ?", (text,)).fetchone()
    conn.close()
    data = bytearray(cache.read_bytes())
    offset = data.find(blob[:size])  # a long row overflows onto other pages: its first bytes are together
    assert offset >= 0 and data.find(blob[:size], offset + 1) < 0
    data[offset:offset + size] = np.random.default_rng(36).bytes(size)
    cache.write_bytes(bytes(data))
    check = sqlite3.connect(cache)
    assert check.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    check.close()


def test_a_damaged_row_is_embedded_again_rewritten_and_reported_once(tmp_path):
    cache = tmp_path / "cache.sqlite"
    texts = [f"Move {d} now, the goal is near." for d in ("up", "down", "left", "right")] * 3
    expected = FakeEncoder(cache_path=cache).encode(texts)
    damage_vector_bytes(cache, texts[1], size=16)  # the fake's vectors are 32 bytes
    lines = []
    again = FakeEncoder(cache_path=cache, log=lines.append)
    np.testing.assert_array_equal(again.encode(texts), expected)
    assert again.fake.batches == [[texts[1]]]  # only the damaged sentence reached the model
    assert len(lines) == 1 and str(cache) in lines[0] and "1 damaged row" in lines[0], lines
    third = FakeEncoder(cache_path=cache, log=lines.append)  # rewritten: nothing to repair now
    np.testing.assert_array_equal(third.encode(texts), expected)
    assert third.model_calls == 0 and len(lines) == 1


def test_a_vector_moved_to_another_sentence_is_refused(tmp_path):
    cache = tmp_path / "cache.sqlite"
    FakeEncoder(cache_path=cache).encode(["Go up.", "Go down."])
    conn = sqlite3.connect(cache)
    (blob,) = conn.execute("SELECT vector FROM vectors WHERE text = 'Go up.'").fetchone()
    conn.execute("UPDATE vectors SET vector = ? WHERE text = 'Go down.'", (blob,))
    conn.commit()
    conn.close()
    lines = []
    again = FakeEncoder(cache_path=cache, log=lines.append)
    np.testing.assert_array_equal(again.encode(["Go down."])[0], FakeModel.vector("Go down."))
    assert "1 damaged row" in lines[0]


def make_legacy_cache(path: Path, model_id: str, rows: dict) -> None:
    """A cache as written before row checksums: the table ``embeddings`` without them."""
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE embeddings (model_id TEXT NOT NULL, text TEXT NOT NULL, vector BLOB NOT NULL,"
                 " PRIMARY KEY (model_id, text)) WITHOUT ROWID")
    conn.execute("CREATE TABLE models (model_id TEXT PRIMARY KEY, dim INTEGER NOT NULL)")
    conn.execute("INSERT INTO models VALUES (?, ?)", (model_id, FakeModel.dim))
    conn.executemany("INSERT INTO embeddings VALUES (?, ?, ?)",
                     [(model_id, t, np.asarray(v, "<f4").tobytes()) for t, v in rows.items()])
    conn.commit()
    conn.close()


def test_an_old_cache_is_verified_by_embedding_again_keeping_the_bytes_of_rows_that_agree(tmp_path):
    cache = tmp_path / "old.sqlite"
    model_id = resolve_model(DEFAULT_MODEL)[1]
    texts = ["Go up.", "Go down.", "Pick it up."]
    rounding = {t: FakeModel.vector(t) + np.float32(1e-7) for t in texts[:2]}  # another batch's float rounding
    make_legacy_cache(cache, model_id, {**rounding, texts[2]: np.zeros(FakeModel.dim, np.float32)})  # the last damaged
    lines = []
    encoder = FakeEncoder(cache_path=cache, log=lines.append)
    out = encoder.encode(texts)
    np.testing.assert_array_equal(out[:2], [rounding[t] for t in texts[:2]])  # the old bytes, results as before
    np.testing.assert_array_equal(out[2], FakeModel.vector(texts[2]))
    assert encoder.model_sentences == 3
    assert len(lines) == 1 and "3 row(s) written before row checksums" in lines[0] and "1 did not match" in lines[0]
    conn = sqlite3.connect(cache)
    assert conn.execute("SELECT COUNT(*) FROM embeddings").fetchone() == (0,)  # every row moved to the checked table
    conn.close()
    again = FakeEncoder(cache_path=cache, log=lines.append)
    np.testing.assert_array_equal(again.encode(texts), out)
    assert again.model_calls == 0 and len(lines) == 1


@pytest.mark.parametrize("damage", ["not a database", "malformed pages"])
def test_a_malformed_cache_file_is_one_error_naming_it_and_the_fix(tmp_path, damage):
    cache = tmp_path / "cache.sqlite"
    if damage == "not a database":
        cache.write_bytes(b"this is not an SQLite file" * 200)
    else:
        FakeEncoder(cache_path=cache).encode([f"sentence {i} " * 20 for i in range(300)])
        sqlite3.connect(cache).execute("PRAGMA wal_checkpoint(TRUNCATE)").close()
        data = bytearray(cache.read_bytes())
        data[4096:12288] = b"\xff" * 8192  # the b-tree pages after the header
        cache.write_bytes(bytes(data))
    with pytest.raises(EmbeddingCacheError) as info:
        FakeEncoder(cache_path=cache).encode([f"sentence {i} " * 20 for i in range(300)])
    message = str(info.value)
    assert "\n" not in message and str(cache) in message and "LTDT_CACHE_DIR" in message
    assert "delete that file" in message and "cache_path" not in message


# -- the real model --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def minilm(tmp_path_factory):
    """The shipped all-MiniLM-L6-v2, loaded once for this module, with a fresh cache."""
    encoder = SentenceEncoder(cache_path=tmp_path_factory.mktemp("cache") / "embeddings.sqlite")
    encoder.encode(["warm up"])  # loads the model
    return encoder


def test_minilm_dimension_and_similarity(minilm):
    assert minilm.dim == 384
    anchor, paraphrase, unrelated = minilm.encode(
        ["Turn left to reach the goal.", "To get to the goal, go left.", "The soup needs more salt."]
    )
    assert np.isclose(np.linalg.norm(anchor), 1.0, atol=1e-4)  # the model normalises its output
    assert anchor @ paraphrase > anchor @ unrelated + 0.2


def test_minilm_second_encode_makes_no_model_call(minilm):
    texts = [f"Step {d} to avoid the enemy number {i}." for d in ("up", "down") for i in range(5)]
    calls, sentences = minilm.model_calls, minilm.model_sentences
    first = minilm.encode(texts)
    assert minilm.model_calls == calls + 1 and minilm.model_sentences == sentences + 10
    second = minilm.encode(texts + texts[:3])
    assert minilm.model_calls == calls + 1  # nothing new reached the model
    np.testing.assert_array_equal(second[:10], first)
    fresh = SentenceEncoder(cache_path=minilm.cache.path)  # another run on the same cache
    np.testing.assert_array_equal(fresh.encode(texts), first)
    assert fresh._model is None and fresh.model_calls == 0


def test_minilm_vectors_do_not_depend_on_the_forward_pass_size(minilm):
    # Short and joined sentences mixed, as a teacher's are: padding them together changes nothing
    # beyond float rounding, so the pass size (model_batch_size) is a speed setting only.
    texts = [f"Go {d}." for d in ("up", "down", "left")] + [
        f"You stepped {d} when the goal was the other way. Now head {e} past the {o} to reach it."
        for d, e, o in (("up", "left", "ghost"), ("down", "right", "wall"), ("left", "up", "door"))]
    vectors = {}
    for size in (1, 2, 256):
        encoder = SentenceEncoder(cache_path=":memory:", model_batch_size=size)
        encoder._model, encoder._dim = minilm.model, minilm.dim  # the loaded model, not a second load
        vectors[size] = encoder.encode(texts)
    np.testing.assert_allclose(vectors[2], vectors[1], atol=1e-5)
    np.testing.assert_allclose(vectors[256], vectors[1], atol=1e-5)


def test_minilm_empty_and_parts(minilm):
    empty = minilm.encode([""])[0]
    np.testing.assert_allclose(empty, minilm.model.encode([""])[0], atol=1e-6)
    assert np.linalg.norm(empty) > 0.5
    zero = SentenceEncoder(cache_path=minilm.cache.path, empty="zero")
    assert not zero.encode([""]).any()
    h, f = "Nice, that was right.", "Now pick up the bottle."
    joined, mean = minilm.encode_parts([(h, f)])[0], minilm.encode_parts([(h, f)], "mean")[0]
    vh, vf, vhf = minilm.encode([h, f, f"{h} {f}"])
    np.testing.assert_allclose(joined, vhf, atol=1e-6)
    np.testing.assert_allclose(mean, (vh + vf) / 2, atol=1e-6)
    np.testing.assert_allclose(minilm.encode_parts([("", "")], "mean")[0], empty, atol=1e-6)


def test_unknown_model_fails_clearly_offline(monkeypatch, tmp_path):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    encoder = SentenceEncoder("no-such-org/no-such-model-xyz", cache_path=tmp_path / "c.sqlite")
    with pytest.raises(OSError, match="cannot load sentence-transformers model 'no-such-org/no-such-model-xyz'.*HF_HUB_OFFLINE=1"):
        encoder.encode(["hello"])
