"""--train-voice FILE: the pool settings also train on every sentence of other writers' pools
(envs.augment.with_train_voices), and such a voice is refused as the evaluation's new voice."""
import json

import pytest

from envs.augment import with_train_voices
from envs.pools import load_pool
from envs.registry import get_spec
from envs.voice import default_eval_voice_path
from ltdt_jax.data import load_dataset
from experiments import rq1

POOL = get_spec("toy").pool_path
VOICE = default_eval_voice_path(POOL)
STRANGER = POOL.with_name("pool_eval_stranger.json")


def test_with_train_voices_adds_every_sentence_of_each_voice_to_the_train_part_only():
    pool, voice, stranger = load_pool(POOL), load_pool(VOICE), load_pool(STRANGER)
    merged = with_train_voices(pool, [voice, stranger, voice])  # a voice twice adds nothing more
    for key, t in pool.templates.items():
        m = merged.templates[key]
        assert m.part("validation") == t.part("validation") and m.part("test") == t.part("test")
        assert m.template == t.template and m.slots == t.slots
        added = m.part("train")[len(t.part("train")):]
        assert m.part("train")[:len(t.part("train"))] == t.part("train")
        assert set(added) == (set(voice.templates[key].paraphrases) | set(stranger.templates[key].paraphrases)) - set(t.paraphrases)
        assert len(added) == len(set(added))
    assert merged.path == f"{pool.path}+{voice.path}+{stranger.path}+{voice.path}"
    assert with_train_voices(pool, []) == pool


@pytest.mark.parametrize("flags", [["--voice-pool", "default"], ["--eval-pool", str(VOICE)]])
def test_a_train_voice_is_refused_as_the_new_voice(tmp_path, capsys, flags):
    with pytest.raises(SystemExit) as exit_:
        rq1.main(["--env", "toy", "--run-dir", str(tmp_path / "run"), "--train-voice", str(VOICE), *flags])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "is also a --train-voice" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_a_train_voice_must_word_every_template(tmp_path, capsys):
    bad = json.loads(VOICE.read_text())
    bad["templates"].pop(next(iter(bad["templates"])))
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(SystemExit) as exit_:
        rq1.main(["--env", "toy", "--run-dir", str(tmp_path / "run"), "--train-voice", str(tmp_path / "bad.json")])
    assert exit_.value.code == 2 and "--train-voice" in capsys.readouterr().err


@pytest.mark.parametrize("env, preset, steps", [("messenger", "medium", 3000), ("alfworld", "medium", 2000),
                                                ("homegrid", "paper", 60_000)])
def test_new_speaker_training_sets_its_four_options(tmp_path, env, preset, steps):
    args = rq1.parse(["--env", env, "--preset", preset, "--run-dir", str(tmp_path / "run"), "--new-speaker-training",
                      "--voice-pool", f"envs/{env}/pool_eval_stranger.json"])
    assert (args.train_silence, args.word_noise, args.train_steps) == (0.1, 0.05, steps)  # twice the preset's
    assert [v.resolve() for v in args.train_voice] == [default_eval_voice_path(get_spec(env).pool_path)]


@pytest.mark.parametrize("flags, says", [
    (["--word-noise", "0.1"], "--new-speaker-training sets --word-noise itself: leave it out"),
    (["--train-steps", "10", "--train-silence", "0.5"], "sets --train-silence, --train-steps itself: leave them out"),
    (["--voice-pool", "default"], "trains on envs/toy/pool_eval_voice.json, the first evaluation voice"),
])
def test_new_speaker_training_refuses_its_options_by_hand_and_its_own_voice(tmp_path, capsys, flags, says):
    with pytest.raises(SystemExit) as exit_:
        rq1.main(["--env", "toy", "--run-dir", str(tmp_path / "run"), "--new-speaker-training", *flags])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and says in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


FAST = ["--no-progress", "--train-steps", "30", "--eval-episodes", "4", "--trajectories", "30", "--seeds", "0"]


@pytest.mark.slow  # a toy rq1 run
def test_rq1_train_voice_words_the_pool_data_from_both_and_says_so(tmp_path):
    rq1.run(["--env", "toy", "--run-dir", str(tmp_path), "--settings", "none", "template_hf", "pool_hf",
             "--train-voice", str(VOICE), "--voice-pool", str(STRANGER), *FAST])
    data = {p.name: json.loads((p / "meta.json").read_text()) for p in (tmp_path / "data").glob("*/*")
            if (p / "meta.json").is_file()}
    assert sorted(n.split("-voices")[0] for n in data) == ["none", "pool_hf", "template_hf"]
    assert [n for n in data if "-voices" in n] == [next(n for n in data if n.startswith("pool_hf"))]  # pool only
    pool_meta = next(m for n, m in data.items() if n.startswith("pool_hf-voices"))
    assert pool_meta["pool"].endswith(f"+{VOICE}")
    voice_only = {s for t in load_pool(VOICE).templates.values() for s in t.paraphrases} - {
        s for t in load_pool(POOL).templates.values() for s in t.paraphrases}
    trained = set(load_dataset(next(p for p in (tmp_path / "data").glob("*/pool_hf-voices*"))).sentences)
    # some trained sentence is worded by the voice alone (its slots filled)
    assert any(any(sentence.startswith(v.split("{")[0]) and v.split("{")[0] for v in voice_only) for sentence in trained)
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["train_voices"] == [str(VOICE)]
