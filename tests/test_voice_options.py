"""Wording nobody trained on: --eval-pool, rq1's robustness measure (--voice-pool), and the
training options for a new voice (--word-noise, --mix-parts, --pool-styles; envs/augment.py).

Each training option is seeded, recorded in the dataset's meta, leaves the no-language data as
it is, and changes the language of the settings it applies to (the style of test_protocol.py's
train-silence tests)."""
import json
from pathlib import Path

import numpy as np
import pytest

from experiments import checked_files, run_directory
from envs.augment import JOINS, add_word_noise, misspell, mix_parts, restyle, styled_pool
from envs.pools import load_pool
from envs.registry import get_spec
from envs.voice import default_eval_voice_path, overlaps, pool_sentences
from experiments import rq1
from ltdt_jax.generate import build_dataset, collect, styles_pool

TOY_VOICE = default_eval_voice_path(get_spec("toy").pool_path)


# ---------------------------------------------------------------------------------------------
# envs/augment.py


def _one_char_edit(a: str, b: str) -> bool:
    """b is a by one deletion, insertion, substitution or swap of neighbours."""
    if abs(len(a) - len(b)) > 1 or a == b:
        return False
    if len(a) == len(b):
        diff = [i for i in range(len(a)) if a[i] != b[i]]
        return len(diff) == 1 or (len(diff) == 2 and diff[1] == diff[0] + 1 and a[diff[0]] == b[diff[1]]
                                  and a[diff[1]] == b[diff[0]])
    short, long_ = sorted((a, b), key=len)
    return any(long_[:i] + long_[i + 1:] == short for i in range(len(long_)))


def test_misspell_is_one_character_edit():
    rng = np.random.default_rng(0)
    for word in ["closer", "left,", "goal.", "a", "it's"] * 20:
        assert _one_char_edit(word, misspell(word, rng)), word


def test_word_noise_is_seeded_and_changes_about_p_of_the_words():
    text = "Nice, that step north got you closer to the goal, now go east twice."
    assert add_word_noise(text, 0.0, np.random.default_rng(0)) == (text, 0)
    a = [add_word_noise(text, 0.2, np.random.default_rng([s, 1])) for s in range(300)]
    assert a == [add_word_noise(text, 0.2, np.random.default_rng([s, 1])) for s in range(300)]
    n_words = len(text.split()) * len(a)
    changed = sum(c for _, c in a) / n_words
    assert 0.14 < changed < 0.22  # p = 0.2, a little under: a swapped neighbour is not drawn again
    assert len({t for t, _ in a}) > 200
    # the three operations all occur: fewer words (drop), the same words reordered (swap), a typo
    outs = [t for t, _ in a]
    assert any(len(t.split()) < len(text.split()) for t in outs)
    assert any(sorted(t.split()) == sorted(text.split()) and t != text for t in outs)
    assert any(len(t.split()) == len(text.split()) and sorted(t.split()) != sorted(text.split()) for t in outs)
    assert add_word_noise("Hi.", 1.0, np.random.default_rng(3))[0] != ""  # never empty


def test_mix_parts_orders_and_joins_only_when_both_parts_are_there():
    rng = np.random.default_rng(0)
    assert mix_parts("Good move.", "", rng) == ("Good move.", "")
    assert mix_parts("", "Go left.", rng) == ("", "Go left.")
    outs = [mix_parts("Good move.", "Go left.", rng) for _ in range(400)]
    assert all(f == "" for _, f in outs)
    texts = {t for t, _ in outs}
    assert "Good move. Go left." in texts and "Go left. Good move." in texts  # both orders
    assert {"Good move; go left.", "Good move, and go left.", "Good move \u2014 go left.", "Good move, go left."} <= texts
    assert len(texts) == 2 * len(JOINS)
    first_f = sum(t.lower().startswith("go left") for t in texts)
    assert first_f == len(JOINS)


def test_restyle_makes_other_styles_and_keeps_the_slots():
    styles = restyle("Please move {direction}.")
    assert styles == ["move {direction}", "please move {direction}", "Could you move {direction}?",
                      "You might want to move {direction}."]
    assert "Nice, that step {direction} got you closer, right?" in restyle("Nice, that step {direction} got you closer.")
    assert "you're nearer the goal" in " ".join(restyle("You are nearer the goal."))


ENVS_DIR = Path(__file__).resolve().parents[1] / "envs"
VOICE_POOLS = sorted(ENVS_DIR.glob("*/pool_eval_voice.json"))


@pytest.mark.parametrize("voice_path", VOICE_POOLS, ids=[p.parent.name for p in VOICE_POOLS])
def test_styled_pool_adds_styles_to_the_train_part_only_and_stays_independent_of_the_eval_voice(voice_path):
    pool = load_pool(voice_path.with_name("pool.json"))
    voice = pool_sentences(load_pool(voice_path))
    styled, left_out = styled_pool(pool, voice)
    added = []
    for key, t in pool.templates.items():
        s = styled.templates[key]
        assert s.part("validation") == t.part("validation") and s.part("test") == t.part("test")
        assert s.part("train")[:len(t.part("train"))] == t.part("train")
        assert s.template == t.template and s.slots == t.slots
        added += s.part("train")[len(t.part("train")):]
    assert len(added) > 2 * sum(len(t.part("train")) for t in pool.templates.values())
    assert overlaps(voice, added) == []  # envs/voice.py's independence check
    assert styled.path.endswith("+styles")
    # the decontamination is what makes it so where a rule lands near an evaluation sentence
    raw, none_left_out = styled_pool(pool)
    raw_added = [s for t in raw.templates.values() for s in t.part("train")]
    assert none_left_out == 0 and (len(overlaps(voice, raw_added)) > 0) == (left_out > 0)
    assert len(raw_added) - left_out == sum(len(t.part("train")) for t in styled.templates.values())


def test_data_generation_decontaminates_against_the_environments_eval_voice():
    pool = load_pool(get_spec("toy").pool_path)
    assert styles_pool(pool, "toy") == styled_pool(pool, pool_sentences(load_pool(TOY_VOICE)))


# ---------------------------------------------------------------------------------------------
# build_dataset


@pytest.fixture(scope="module")
def toy_trajectories():
    return collect("toy", "rq1", range(30), progress=False)


def _texts(dataset):
    return [dataset.sentences[i] for row, v in zip(dataset.lang_ids, dataset.valid) for i in row[v]]


OPTIONS = [dict(word_noise=0.2), dict(mix_parts=True), dict(pool_styles=True)]
IDS = ["word_noise", "mix_parts", "pool_styles"]


@pytest.mark.parametrize("options", OPTIONS, ids=IDS)
def test_an_option_changes_the_language_and_nothing_else(toy_trajectories, encoder, options):
    base = build_dataset(toy_trajectories, "toy", "pool_hf", encoder)
    new = build_dataset(toy_trajectories, "toy", "pool_hf", encoder, **options)
    old_texts, new_texts = _texts(base), _texts(new)
    assert np.mean([a != b for a, b in zip(old_texts, new_texts)]) > 0.1
    assert set(new.sentences) - set(base.sentences)
    for field in ("states", "actions", "rewards", "valid", "task_ids"):
        np.testing.assert_array_equal(getattr(new, field), getattr(base, field))
    name = next(iter(options))
    assert new.meta[name] == options[name] and base.meta[name] in (0.0, False)


def test_the_options_are_recorded_in_meta(toy_trajectories, encoder):
    d = build_dataset(toy_trajectories, "toy", "pool_hf", encoder, word_noise=0.1, mix_parts=True, pool_styles=True)
    assert d.meta["word_noise"] == 0.1 and 0.05 < d.meta["noised_word_fraction"] < 0.12
    assert d.meta["mix_parts"] is True and d.meta["mixed_step_fraction"] > 0.5  # the toy gives H and F mostly
    assert d.meta["pool_styles"] is True and d.meta["pool"].endswith("pool.json+styles")
    assert d.meta["pool_styles_left_out"] == 0


@pytest.mark.parametrize("options", OPTIONS, ids=IDS)
def test_an_option_is_seeded(toy_trajectories, encoder, options):
    def texts(seed):
        return _texts(build_dataset(toy_trajectories, "toy", "pool_hf", encoder, seed=seed, **options))

    assert texts(0) == texts(0)
    assert texts(0) != texts(1)


@pytest.mark.parametrize("options", [*OPTIONS, dict(word_noise=0.3, mix_parts=True, pool_styles=True)])
def test_an_option_leaves_the_no_language_data_unchanged(toy_trajectories, encoder, options):
    plain = build_dataset(toy_trajectories, "toy", "none", encoder)
    new = build_dataset(toy_trajectories, "toy", "none", encoder, **options)
    for field in ("states", "actions", "rewards", "valid", "lang_ids", "lang_table", "task_ids", "task_table"):
        np.testing.assert_array_equal(getattr(new, field), getattr(plain, field))
    assert new.sentences == plain.sentences


def test_mix_parts_only_touches_steps_with_both_parts_and_styles_only_pool_settings(toy_trajectories, encoder):
    for setting in ("pool_h", "template_f"):
        assert _texts(build_dataset(toy_trajectories, "toy", setting, encoder, mix_parts=True)) == \
            _texts(build_dataset(toy_trajectories, "toy", setting, encoder))
    assert _texts(build_dataset(toy_trajectories, "toy", "template_hf", encoder, pool_styles=True)) == \
        _texts(build_dataset(toy_trajectories, "toy", "template_hf", encoder))
    # the paraphrase draws are unchanged by mixing: every mixed text holds the same two sentences
    base = _texts(build_dataset(toy_trajectories, "toy", "template_hf", encoder))
    mixed = _texts(build_dataset(toy_trajectories, "toy", "template_hf", encoder, mix_parts=True))
    norm = lambda t: sorted(w.strip(".,;:\u2014").lower() for w in t.split() if w.strip(".,;:\u2014") and w != "and")
    assert all(norm(a) == norm(b) for a, b in zip(base, mixed))


def test_mix_parts_needs_joined_parts(toy_trajectories, encoder, tmp_path, capsys):
    with pytest.raises(ValueError, match="combine='join'"):
        build_dataset(toy_trajectories, "toy", "pool_hf", encoder, mix_parts=True, combine="mean")
    with pytest.raises(SystemExit):
        rq1.main(["--env", "toy", "--run-dir", str(tmp_path / "r"), "--mix-parts", "--combine", "mean"])
    assert "--mix-parts" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# --eval-pool


def _fake_evaluation(monkeypatch):
    import ltdt_jax.agent
    import ltdt_jax.evaluate

    seen = []

    class Report:
        episodes, per_agent, teacher_stats = [], [], {}
        overall = {m: {"mean": 0.0, "std": 0.0, "ci95": 0.0, "n": 1} for m in ltdt_jax.evaluate.METRICS}

    def fake_evaluate(env_name, policy, seeds, encoder, **kw):
        seen.append(kw["teacher"].pool.path)
        return Report()

    cfg = type("Cfg", (), {"target_return": 1.0, "return_scale": 1.0, "context_len": 2, "num_steps": 1})()
    monkeypatch.setattr(ltdt_jax.agent, "load_agent", lambda d, step=None: (cfg, cfg, None, {}, {"seeds": [0]}))
    monkeypatch.setattr(ltdt_jax.evaluate, "ModelPolicy", lambda *a: None)
    monkeypatch.setattr(ltdt_jax.evaluate, "evaluate", fake_evaluate)
    monkeypatch.setattr(run_directory.RunDirectory, "encoder", None)
    return seen


def test_eval_pool_words_the_evaluation_and_is_in_its_key_and_meta(tmp_path, monkeypatch):
    seen = _fake_evaluation(monkeypatch)
    agent = tmp_path / "agents" / "rq1-pool_hf-x"
    contexts = {}
    for name, flag in (("default", []), ("voice", ["--eval-pool", str(TOY_VOICE)])):
        args = rq1.parse(["--env", "toy", "--run-dir", str(tmp_path), "--no-progress", *flag])
        contexts[name] = ctx = run_directory.RunDirectory(args, "rq1")
        result = ctx.evaluation(agent, "rq1", "simulated-human")
        assert result["eval_pool"] == str(ctx.eval_pool_path)
    assert seen == [str(get_spec("toy").pool_path), str(TOY_VOICE)]
    files = sorted(p.name for p in (tmp_path / "eval").glob("*.json"))
    assert len(files) == 2  # two cache entries, one per wording
    # the same wording again is the same cache entry: nothing is evaluated twice
    contexts["default"].evaluation(agent, "rq1", "simulated-human")
    assert len(seen) == 2
    # rq1's voice evaluation with an explicit pool is the same cache entry as --eval-pool's
    contexts["default"].evaluation(agent, "rq1", "simulated-human", eval_pool=TOY_VOICE)
    assert len(seen) == 2
    assert contexts["voice"].protocol()["eval_pool"] == str(TOY_VOICE)
    assert contexts["voice"].protocol()["eval_pool_digest"] == checked_files.file_digest(TOY_VOICE)
    assert contexts["default"].protocol()["eval_pool"] == str(get_spec("toy").pool_path)


def _pool_file(path: Path, templates: dict, split=None) -> Path:
    path.write_text(json.dumps({"env": "toy", "format_version": 1, "templates": templates,
                                "split": split or {"train": 0.0, "validation": 0.0, "test": 1.0}}))
    return path


def test_a_bad_eval_pool_is_refused_at_parse_time(tmp_path, capsys):
    toy = json.loads(get_spec("toy").pool_path.read_text())["templates"]
    no_move = _pool_file(tmp_path / "a.json", {k: v for k, v in toy.items() if k != "move"})
    other_slots = _pool_file(tmp_path / "b.json", dict(toy, move={"kind": "foresight", "template": "Go {where}.",
                                                                  "paraphrases": ["Go {where}."]}))
    no_test = _pool_file(tmp_path / "c.json", toy, split={"train": 1.0, "validation": 0.0, "test": 0.0})
    cases = [(tmp_path / "missing.json", "does not exist"), (no_move, "no template for key(s) ['move']"),
             (other_slots, "has slots ['where']"), (no_test, "test part nothing"),
             (default_eval_voice_path(get_spec("messenger").pool_path), "no template for key(s)")]
    for flag in ("--eval-pool", "--voice-pool"):
        for path, message in cases:
            with pytest.raises(SystemExit) as exit_info:
                rq1.main(["--env", "toy", "--run-dir", str(tmp_path / "never"), flag, str(path)])
            assert exit_info.value.code == 2
            err = capsys.readouterr().err
            assert flag in err and message in err, (flag, path, err)
    assert not (tmp_path / "never").exists()
    with pytest.raises(SystemExit):
        rq1.main(["--env", "toy", "--run-dir", str(tmp_path / "never"), "--word-noise", "1.5"])
    assert "--word-noise" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# rq1 --voice-pool: the robustness measure


def _evaluation(successes):
    return {"per_agent": [{"agent": i, "success": s} for i, s in enumerate(successes)]}


def test_robustness_fraction_per_seed_and_from_the_means():
    own = {"none": _evaluation([0.2, 0.2, 0.3]), "pool_hf": _evaluation([0.6, 0.4, 0.3])}
    voice = {"none": _evaluation([0.1, 0.2, 0.3]), "pool_hf": _evaluation([0.3, 0.3, 0.4])}
    m = rq1.robustness(own, voice)["pool_hf"]
    np.testing.assert_allclose(m["gain_own_per_seed"], [0.4, 0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(m["gain_voice_per_seed"], [0.2, 0.1, 0.1], atol=1e-12)
    assert m["fraction"] == pytest.approx((0.4 / 3) / (0.6 / 3))
    assert m["fraction_per_seed"][:2] == pytest.approx([0.5, 0.5]) and m["fraction_per_seed"][2] is None
    assert m["fraction_seed_mean"] is None  # a seed's fraction is undefined: no interval over seeds
    assert m["success_own"]["mean"] == pytest.approx(0.4333333)
    worse = rq1.robustness({"none": _evaluation([0.5] * 3), "pool_hf": _evaluation([0.4] * 3)},
                           {"none": _evaluation([0.5] * 3), "pool_hf": _evaluation([0.5] * 3)})["pool_hf"]
    assert worse["fraction"] is None and worse["fraction_per_seed"] == [None] * 3
    assert "undefined" in rq1.robustness_markdown({"none": rq1.robustness(own, voice)["none"], "pool_hf": worse},
                                                  TOY_VOICE)
    full = rq1.robustness({"none": _evaluation([0.1, 0.2, 0.1]), "pool_hf": _evaluation([0.5, 0.6, 0.3])},
                          {"none": _evaluation([0.1, 0.2, 0.1]), "pool_hf": _evaluation([0.3, 0.2, 0.2])})["pool_hf"]
    assert full["fraction_seed_mean"] == pytest.approx(np.mean([0.5, 0.0, 0.5]))
    assert full["fraction_seed_ci95"] > 0


FAST = ["--no-progress", "--train-steps", "30", "--eval-episodes", "4", "--trajectories", "30", "--seeds", "0"]


@pytest.mark.slow  # four rq1 runs (28 s); the options, --eval-pool and the robustness measure are checked above by default
def test_rq1_voice_pool_and_options_reuse_what_they_can(tmp_path, monkeypatch):
    import ltdt_jax.evaluate
    import ltdt_jax.train

    argv = ["--env", "toy", "--run-dir", str(tmp_path), "--settings", "none", "pool_hf", *FAST]
    rq1.run(argv)  # the default: no wording column, no robustness
    results = json.loads((tmp_path / "results.json").read_text())
    assert "robustness" not in results and all("wording" not in r for r in results["rows"])
    assert results["eval_pool"] == str(get_spec("toy").pool_path)

    real_train, trained = ltdt_jax.train.train, []
    monkeypatch.setattr(ltdt_jax.train, "train", lambda *a, **k: (trained.append(str(a[3])), real_train(*a, **k))[1])
    real_evaluate, evaluated = ltdt_jax.evaluate.evaluate, []
    monkeypatch.setattr(ltdt_jax.evaluate, "evaluate",
                        lambda *a, **k: (evaluated.append(k["teacher"].pool.path), real_evaluate(*a, **k))[1])
    out = rq1.run([*argv, "--voice-pool", "default"])
    assert trained == [] and evaluated == [str(TOY_VOICE)] * 2  # only the new-voice evaluations are new
    results = json.loads((tmp_path / "results.json").read_text())
    assert [(r["setting"], r["wording"]) for r in results["rows"]] == [
        ("none", rq1.OWN), ("pool_hf", rq1.OWN), ("none", rq1.VOICE), ("pool_hf", rq1.VOICE)]
    assert results["voice_pool"] == str(TOY_VOICE) and set(results["robustness"]) == {"none", "pool_hf"}
    assert out["robustness"]["pool_hf"]["fraction"] == results["robustness"]["pool_hf"]["fraction"]
    assert "Robustness to a new voice" in (tmp_path / "summary.md").read_text()

    rq1.run([*argv, "--voice-pool", "default", "--word-noise", "0.1", "--mix-parts", "--pool-styles"])
    assert len(trained) == 1 and "rq1-pool_hf" in trained[0]  # the no-language agent is shared
    data = sorted(p.name for p in (tmp_path / "data").glob("*/*") if (p / "meta.json").is_file())
    assert data == ["none", "pool_hf", "pool_hf-noise0.1-mixed-styles"]
    meta = json.loads(next((tmp_path / "data").glob("*/pool_hf-noise0.1-mixed-styles/meta.json")).read_text())
    assert (meta["word_noise"], meta["mix_parts"], meta["pool_styles"]) == (0.1, True, True)
    results = json.loads((tmp_path / "results.json").read_text())
    assert (results["word_noise"], results["mix_parts"], results["pool_styles"]) == (0.1, True, True)
