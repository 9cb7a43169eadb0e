"""The paper's evaluation protocol and training with silence.

MetaWorld agents are evaluated with the paper's random disturbances unless ``--no-disturbances``;
an action the environment overrides reaches the agent's context and the teacher as it was run;
``--train-silence P`` silences a fraction P of the training steps, at the same steps in every
language setting, seeded, and leaves the no-language data as it is; ``--part-drop P`` (the
official MetaWorld data's) keeps one part of a fraction P of the H+F steps, alike.
"""
import dataclasses
import json

import numpy as np
import pytest

from experiments import figures, presets, results_files, run_directory
from envs.registry import get_spec
from experiments import rq1
from ltdt_jax.generate import SILENCE, build_dataset, collect, silenced_steps


# ---------------------------------------------------------------------------------------------
# Evaluation protocol


def test_metaworld_task_sets_are_evaluated_with_disturbances():
    spec = get_spec("metaworld")
    assert spec.eval_task_set("rq1") == "rq1_disturbed"
    assert spec.eval_task_set("rq2_adapt") == "rq2_adapt_disturbed"
    assert spec.tasks["rq1_disturbed"].env_kwargs["disturbances"] is True
    assert not spec.tasks["rq1"].env_kwargs.get("disturbances", False)
    assert spec.eval_task_set("rq1", disturbances=False) == "rq1"
    # the other environments evaluate on the task sets they train on (their protocol has no disturbances)
    for name in ("toy", "messenger", "homegrid", "alfworld"):
        assert get_spec(name).eval_task_set("rq1") == "rq1"


# Episode caps of the official evaluators (official_code_notes.md, env_rules.md): Messenger
# max_ep_len 50; HomeGrid's loop runs to max_ep_len 100 (its 50-step truncation is ignored);
# ALFWorld max_nb_steps_per_episode 100; MetaWorld 30 macro steps.
@pytest.mark.parametrize("env, cap", [("messenger", 50), ("homegrid", 100), ("alfworld", 100), ("metaworld", 30)])
def test_episode_caps_are_the_official_evaluators(env, cap):
    assert get_spec(env).max_episode_steps == cap


def test_evaluation_episodes_never_reuse_a_training_seed():
    """The official Messenger/MetaWorld evaluators reuse seeds 0..99 of their training data; ours
    start past every seed a preset generates (training, then adaptation data)."""
    largest = max(max(s.rq1_trajectories, s.rq2_pretrain_trajectories) for s in presets.SIZES.values())
    episodes = max(s.eval_episodes for s in presets.SIZES.values())
    assert presets.EVAL_SEED_OFFSET > 20 * largest  # 20x: MetaWorld's success-only generation retries
    assert presets.ADAPT_SEED_OFFSET - presets.EVAL_SEED_OFFSET > episodes  # evaluation below adaptation data


@pytest.mark.parametrize("flag, expected", [([], True), (["--no-disturbances"], False)])
def test_metaworld_evaluations_use_the_disturbed_task_sets_unless_told_not_to(tmp_path, monkeypatch, flag, expected):
    """Context.evaluation (every experiment's evaluation) builds the environment with disturbances."""
    import ltdt_jax.agent
    import ltdt_jax.evaluate

    seen = []

    class Report:
        episodes, per_agent, teacher_stats = [], [], {}
        overall = {m: {"mean": 0.0, "std": 0.0, "ci95": 0.0, "n": 1} for m in ltdt_jax.evaluate.METRICS}

    def fake_evaluate(env_name, policy, seeds, encoder, **kw):
        seen.append(kw["env_kwargs"])
        return Report()

    cfg = type("Cfg", (), {"target_return": 1.0, "return_scale": 1.0, "context_len": 2, "num_steps": 1})()
    monkeypatch.setattr(ltdt_jax.agent, "load_agent", lambda d, step=None: (cfg, cfg, None, {}, {"seeds": [0]}))
    monkeypatch.setattr(ltdt_jax.evaluate, "ModelPolicy", lambda *a: None)
    monkeypatch.setattr(ltdt_jax.evaluate, "evaluate", fake_evaluate)
    args = rq1.parse(["--env", "metaworld", "--run-dir", str(tmp_path), "--no-progress", *flag])
    ctx = run_directory.RunDirectory(args, "rq1")
    monkeypatch.setattr(run_directory.RunDirectory, "encoder", None)
    agent = tmp_path / "agents" / "rq1-none-x"
    for task_set in ("rq1", "rq2_adapt"):
        result = ctx.evaluation(agent, task_set, "none")
        assert result["task_set"] == (f"{task_set}_disturbed" if expected else task_set)
    assert [kw.get("disturbances", False) for kw in seen] == [expected, expected]
    assert [kw["task"] for kw in seen] == ["assembly", "hammer"]
    assert ctx.protocol()["eval_task_sets"]["rq1"] == ("rq1_disturbed" if expected else "rq1")


class OverridingToy:
    """The toy world, except that the environment runs action 0 at step 1 whatever it is given
    and says so in ``info["executed_action"]`` (as MetaWorld does on a forced disturbance)."""

    def __init__(self, **kw):
        from envs.toy.env import ToyEnv

        self.inner, self.t = ToyEnv(**kw), 0

    def reset(self, seed=None):
        self.t = 0
        return self.inner.reset(seed=seed)

    def step(self, action):
        if self.t == 1:
            action = 0
        self.t += 1
        obs, reward, terminated, truncated, info = self.inner.step(action)
        return obs, reward, terminated, truncated, dict(info, executed_action=np.array([action]))


def test_an_overridden_action_reaches_the_context_and_the_teacher_as_run(monkeypatch, encoder):
    import ltdt_jax.evaluate as E

    spec = dataclasses.replace(get_spec("toy"), make_env=OverridingToy)
    monkeypatch.setattr(E, "get_spec", lambda name: spec)
    contexts, taught = [], []

    class Policy:
        num_agents = 1

        def __call__(self, context, infos):
            contexts.append({k: v.copy() for k, v in context.items()})
            return np.full((len(infos), 1), 3)  # always action 3

    class Teacher:
        def reset(self, num_envs, seed):
            pass

        def __call__(self, infos, last_actions, active):
            taught.append(None if last_actions is None else np.array(last_actions))
            return [SILENCE] * len(infos)

    E.evaluate("toy", Policy(), [0, 1, 2], encoder, teacher=Teacher(), target_return=1.0, return_scale=1.0,
               context_len=4, progress=False)
    # step 0 ran 3 and step 1 was overridden to 0: the context of step 2 holds (3, 0), the teacher saw 3 then 0
    assert contexts[2]["actions"][0, :, -3:-1, 0].tolist() == [[3, 0]] * 3
    assert taught[1][:, 0].tolist() == [3, 3, 3] and taught[2][:, 0].tolist() == [0, 0, 0]


# ---------------------------------------------------------------------------------------------
# Training with silence


@pytest.fixture(scope="module")
def toy_trajectories():
    return collect("toy", "rq1", range(120), progress=False)


def _texts(dataset):
    return [[dataset.sentences[i] for i in row[v]] for row, v in zip(dataset.lang_ids, dataset.valid)]


def test_train_silence_silences_a_fraction_p_of_steps_within_binomial_noise(toy_trajectories, encoder):
    p = 0.3
    base = build_dataset(toy_trajectories, "toy", "pool_hf", encoder)
    quiet = build_dataset(toy_trajectories, "toy", "pool_hf", encoder, train_silence=p)
    n = int(base.valid.sum())
    silent = quiet.lang_ids[quiet.valid] == quiet.meta["silence_id"]
    assert quiet.sentences[quiet.meta["silence_id"]] == ""
    assert not (base.lang_ids[base.valid] == base.meta["silence_id"]).any()  # the toy teacher always speaks
    assert abs(silent.mean() - p) < 4 * np.sqrt(p * (1 - p) / n)
    assert quiet.meta["train_silence"] == p and quiet.meta["silenced_step_fraction"] == pytest.approx(silent.mean())
    # the steps not silenced keep exactly the sentences they had without silence
    kept = np.array([t for row in _texts(quiet) for t in row]) != ""
    np.testing.assert_array_equal(np.array([t for row in _texts(base) for t in row])[kept],
                                  np.array([t for row in _texts(quiet) for t in row])[kept])
    # everything but the language is the same data
    for field in ("states", "actions", "rewards", "valid", "task_ids"):
        np.testing.assert_array_equal(getattr(quiet, field), getattr(base, field))


def test_train_silence_is_seeded_and_the_same_steps_in_every_setting(toy_trajectories, encoder):
    def silent(setting, seed=0):
        d = build_dataset(toy_trajectories, "toy", setting, encoder, train_silence=0.5, seed=seed)
        return d.lang_ids[d.valid] == d.meta["silence_id"]

    first = silent("pool_hf")
    np.testing.assert_array_equal(first, silent("pool_hf"))
    np.testing.assert_array_equal(first, silent("template_f"))
    assert (first != silent("pool_hf", seed=1)).any()
    assert silenced_steps(0, 5, 10, 0.0).sum() == 0 and silenced_steps(0, 5, 1000, 1.0).all()


def test_train_silence_leaves_the_no_language_data_unchanged(toy_trajectories, encoder):
    plain = build_dataset(toy_trajectories, "toy", "none", encoder)
    quiet = build_dataset(toy_trajectories, "toy", "none", encoder, train_silence=0.7)
    for field in ("states", "actions", "rewards", "valid", "lang_ids", "lang_table", "task_ids", "task_table"):
        np.testing.assert_array_equal(getattr(quiet, field), getattr(plain, field))


def test_part_drop_keeps_one_part_of_a_fraction_p_of_h_f_steps_seeded_and_alike_in_every_setting(
        toy_trajectories, encoder):
    p = 0.4
    # template sentences are fixed per template, so a step's H+F text is its H text, then its F text
    base = build_dataset(toy_trajectories, "toy", "template_hf", encoder)
    h, f = (_texts(build_dataset(toy_trajectories, "toy", s, encoder)) for s in ("template_h", "template_f"))
    drop = build_dataset(toy_trajectories, "toy", "template_hf", encoder, part_drop=p)
    both = only_h = only_f = 0
    for got, a, b, ab in zip(*(sum(rows, []) for rows in (_texts(drop), h, f, _texts(base)))):
        if not (a and b):  # one part said (the first step has no hindsight): nothing to drop
            assert got == ab
            continue
        assert got in (ab, a, b)
        both, only_h, only_f = both + (got == ab), only_h + (got == a), only_f + (got == b)
    n = both + only_h + only_f
    assert abs((only_h + only_f) / n - p) < 4 * np.sqrt(p * (1 - p) / n)
    assert abs(only_h / (only_h + only_f) - 0.5) < 4 * np.sqrt(0.25 / (only_h + only_f))
    assert drop.meta["part_drop"] == p
    assert drop.meta["dropped_part_fraction"] == pytest.approx((only_h + only_f) / drop.valid.sum())
    for field in ("states", "actions", "rewards", "valid", "task_ids"):
        np.testing.assert_array_equal(getattr(drop, field), getattr(base, field))
    # seeded, and the draws depend on neither the setting nor the pool: pool H+F drops as many steps
    assert _texts(build_dataset(toy_trajectories, "toy", "template_hf", encoder, part_drop=p)) == _texts(drop)
    assert _texts(build_dataset(toy_trajectories, "toy", "template_hf", encoder, part_drop=p, seed=1)) != _texts(drop)
    pool = build_dataset(toy_trajectories, "toy", "pool_hf", encoder, part_drop=p)
    assert pool.meta["dropped_part_fraction"] == drop.meta["dropped_part_fraction"]
    for setting in ("none", "template_h", "pool_f"):  # no step says both parts
        np.testing.assert_array_equal(build_dataset(toy_trajectories, "toy", setting, encoder, part_drop=p).lang_ids,
                                      build_dataset(toy_trajectories, "toy", setting, encoder).lang_ids)


@pytest.mark.slow  # end to end: four toy rq1 runs (CI's slow step); the datasets' silence and part drop are checked above
def test_train_silence_and_part_drop_runs_reuse_the_no_language_agent_and_state_norm_none_does_not(tmp_path, monkeypatch):
    import ltdt_jax.train
    from ltdt_jax.agent import load_agent

    fast = ["--no-progress", "--train-steps", "30", "--eval-episodes", "4", "--trajectories", "30", "--seeds", "0"]
    argv = ["--env", "toy", "--run-dir", str(tmp_path), "--settings", "none", "pool_hf", *fast]
    rq1.run(argv)
    real_train, trained = ltdt_jax.train.train, []
    monkeypatch.setattr(ltdt_jax.train, "train", lambda *a, **k: (trained.append(str(a[3])), real_train(*a, **k))[1])
    rq1.run([*argv, "--train-silence", "0.5"])
    assert len(trained) == 1 and "pool_hf" in trained[0]
    data = sorted(p.name for p in (tmp_path / "data").glob("*/*") if (p / "meta.json").is_file())
    assert data == ["none", "pool_hf", "pool_hf-silence0.5"]
    meta = json.loads(next((tmp_path / "data").glob("*/pool_hf-silence0.5/meta.json")).read_text())
    assert meta["train_silence"] == 0.5
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["train_silence"] == 0.5 and results["pad_language"] == "masked"
    assert results["state_norm"] == "data" and results["part_drop"] == 0.0
    # --part-drop: new H+F data and agent, the no-language agent reused again
    rq1.run([*argv, "--part-drop", "0.3"])
    assert len(trained) == 2 and "pool_hf" in trained[1]
    meta = json.loads(next((tmp_path / "data").glob("*/pool_hf-partdrop0.3/meta.json")).read_text())
    assert meta["part_drop"] == 0.3 and json.loads((tmp_path / "results.json").read_text())["part_drop"] == 0.3
    # the official MetaWorld code's states, not normalised: part of the model, so the agent is new
    rq1.run([*argv[:4], "--settings", "none", *fast, "--state-norm", "none"])
    assert len(trained) == 3 and "none" in trained[2] and len(list((tmp_path / "agents").iterdir())) == 5
    model_cfg, _, _, stats, _ = load_agent(f"{trained[2]}/checkpoints")
    assert model_cfg.state_norm == "none" and not stats["mean"].any() and (stats["std"] == 1).all()


def test_train_silence_out_of_range_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        rq1.main(["--env", "toy", "--run-dir", str(tmp_path / "r"), "--train-silence", "1.5"])
    assert exit_info.value.code == 2
    assert "--train-silence" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# What the results files say


def _row(runs, ci=0.3, se=0.05):
    return {"setting": "none", "runs": runs, "episodes_per_run": 10, **{
        f"{m}_{k}": v for m in ("return", "success", "path_weighted_return", "length")
        for k, v in (("mean", 0.5), ("std", 0.1), ("ci95", ci), ("episode_se", se))}}


def test_error_bars_are_a_ci_over_3_or_more_runs_and_the_episode_se_below():
    errs, caption = figures.error_bars([_row(5)], "success")
    assert errs == [0.3] and "95% CI over 5 seeds" in caption
    errs, caption = figures.error_bars([_row(2)], "success")
    assert errs == [0.05] and "standard error over episodes" in caption
    text = results_files.summary_markdown("rq1", [_row(2)], {"env": "toy", "preset": "x"}, "success")
    assert "0.500 ± 0.050" in text and "standard error over all episodes" in text


def test_a_smoke_summary_says_whether_it_supports_a_conclusion():
    plumbing = results_files.summary_markdown("rq1", [_row(2)], {"env": "homegrid", "preset": "smoke"}, "success")
    assert results_files.SMOKE_PLUMBING in plumbing
    assert "smoke" not in results_files.summary_markdown("rq1", [_row(5)], {"env": "homegrid", "preset": "medium"}, "success")


def test_a_summary_says_why_the_path_weighted_return_is_missing():
    row = dict(_row(5), path_weighted_return_mean=float("nan"), path_weighted_return_ci95=float("nan"))
    text = results_files.summary_markdown("rq1", [row], {"env": "metaworld", "preset": "medium"}, "success")
    assert "| n/a |" in text and "nan" not in text and "no episode had the expert's path length" in text
    assert "n/a" not in results_files.summary_markdown("rq1", [_row(5)], {"env": "homegrid", "preset": "medium"}, "success")
