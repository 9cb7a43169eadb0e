"""The experiment commands, in-process on tiny sizes: outputs, resume, and input errors."""
import json
import types

import pytest

from experiments import command_line, error_exit, phase_times, presets, results_files, teacher_options
from experiments import aligned, corrupted, difficulty, frequency, rq1, rq2
from ltdt_jax.errors import RunError

FAST = ["--no-progress", "--train-steps", "60", "--eval-episodes", "6", "--trajectories", "40", "--seeds", "0", "1"]
OUTPUTS = ("config.json", "results.json", "results.csv", "episodes.csv", "summary.md", "figure.png")


def assert_outputs(run_dir):
    for name in OUTPUTS:
        assert (run_dir / name).is_file() and (run_dir / name).stat().st_size > 0, name
    assert not list(run_dir.glob(".*.tmp"))


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    """One shared run directory: the later commands reuse the rq1 agents they need."""
    run_dir = tmp_path_factory.mktemp("toy")
    out = rq1.run(["--env", "toy", "--run-dir", str(run_dir), *FAST])
    return run_dir, out


@pytest.mark.slow  # end to end: a toy run of the command (CI's slow step); bad input is checked below
def test_rq1_writes_every_output_with_one_row_per_setting(toy_run):
    run_dir, out = toy_run
    assert_outputs(run_dir)
    results = json.loads((run_dir / "results.json").read_text())
    assert [r["setting"] for r in results["rows"]] == list(presets.RQ1_SETTINGS)
    assert all(r["runs"] == 2 and r["episodes_per_run"] == 6 for r in results["rows"])
    assert len(results["episodes"]) == 5 * 2 * 6
    assert "| pool_hf |" in (run_dir / "summary.md").read_text()
    meta = json.loads(next((run_dir / "data").glob("*/pool_hf/meta.json")).read_text())
    assert meta["env"] == "toy" and meta["pool_split"] == "train"  # training data is worded from the train split


@pytest.mark.slow  # the toy run above (end to end)
def test_rq1_logs_every_agent_to_tensorboard(toy_run):
    from ltdt_jax import tblog

    run_dir, _ = toy_run
    agents = sorted((run_dir / "agents").iterdir())
    assert len(agents) == len(presets.RQ1_SETTINGS)
    for agent in agents:
        for seed in (0, 1):
            files = list(tblog.seed_dir(agent, seed).glob("events.out.tfevents.*"))
            assert files and all(f.stat().st_size > 0 for f in files), (agent.name, seed)
            tags = {tag for tag, _, _ in tblog.read_scalars(tblog.seed_dir(agent, seed))}
            assert {"train/loss", "train/lr", "train/steps_per_s",
                    "eval/rq1/simulated-human/success", "eval/rq1/simulated-human/return"} <= tags


@pytest.mark.slow  # the toy run above (end to end)
def test_results_say_where_the_time_went(toy_run, capsys):
    run_dir, _ = toy_run
    timings = json.loads((run_dir / "results.json").read_text())["timings_s"]
    assert set(phase_times.PHASES) <= set(timings) and {"other", "total"} <= set(timings)
    assert all(isinstance(v, float) and v >= 0 for v in timings.values()), timings
    # rollouts, embedding, compile, training and evaluation all happened in this fresh run
    assert all(timings[p] > 0 for p in phase_times.PHASES), timings
    assert sum(timings[p] for p in (*phase_times.PHASES, "other")) == pytest.approx(timings["total"], abs=0.1)


@pytest.mark.slow  # the toy run above (end to end)
def test_finished_work_is_skipped_on_rerun(toy_run, monkeypatch):
    run_dir, _ = toy_run
    calls = []
    import ltdt_jax.evaluate
    import ltdt_jax.train

    monkeypatch.setattr(ltdt_jax.train, "train", lambda *a, **k: calls.append("train"))
    monkeypatch.setattr(ltdt_jax.evaluate, "evaluate", lambda *a, **k: calls.append("evaluate"))
    rq1.run(["--env", "toy", "--run-dir", str(run_dir), *FAST])
    assert calls == []


@pytest.mark.slow  # a sweep of rq1 runs (12 s); resuming a training is in test_train.py, the default run
def test_interrupted_sweep_resumes_where_it_stopped(tmp_path, monkeypatch):
    import ltdt_jax.train

    real_train, trained = ltdt_jax.train.train, []

    def flaky(*args, **kwargs):
        if len(trained) == 2:
            raise KeyboardInterrupt  # Ctrl-C during the third agent
        trained.append(args[3])
        return real_train(*args, **kwargs)

    monkeypatch.setattr(ltdt_jax.train, "train", flaky)
    argv = ["--env", "toy", "--run-dir", str(tmp_path), "--settings", "none", "template_f", "pool_hf", *FAST]
    with pytest.raises(KeyboardInterrupt):
        rq1.run(argv)
    done_before = sorted(p.parent.name for p in (tmp_path / "agents").glob("*/DONE"))
    assert len(done_before) == 2
    retrained = []
    monkeypatch.setattr(ltdt_jax.train, "train", lambda *a, **k: (retrained.append(a[3]), real_train(*a, **k))[1])
    rq1.run(argv)
    assert len(retrained) == 1 and "pool_hf" in str(retrained[0])
    assert_outputs(tmp_path)


@pytest.mark.slow  # end to end: a toy run of the command (CI's slow step); bad shots and draws are checked below
def test_rq2_lines_over_shots_and_adapt_lr_retrains_only_the_adapted_agent(tmp_path, monkeypatch):
    import ltdt_jax.train
    from ltdt_jax.agent import load_agent

    out = rq2.run(["--env", "toy", "--run-dir", str(tmp_path), "--shots", "0", "3", "5", "--settings", "none", "pool_hf", *FAST])
    assert_outputs(tmp_path)
    assert sorted((r["setting"], r["shots"]) for r in out["rows"]) == [
        (s, n) for s in ("none", "pool_hf") for n in (0, 3, 5)]
    # 0 shots is the pre-trained agent itself, evaluated on the unseen task: nothing adapted for it
    assert sorted(d.name.rsplit("-", 1)[0] for d in (tmp_path / "agents").iterdir()) == sorted(
        [f"rq2-pretrain-{s}" for s in ("none", "pool_hf")] + [f"rq2-{s}-adapt{n}-pool_hf" for s in ("none", "pool_hf") for n in (3, 5)])
    evaluated = {json.loads(f.read_text())["agent"] for f in (tmp_path / "eval").glob("*.json")}
    assert {"rq2-pretrain-none", "rq2-pretrain-pool_hf"} <= {a.rsplit("-", 1)[0] for a in evaluated}
    assert json.loads((tmp_path / "results.json").read_text())["adapt_lr"] is None  # the preset's
    # --adapt-lr and --adapt-draw: the pre-trained agent is reused, the adapted one trained anew at
    # that rate on another draw of the unseen task's trajectories
    real_train, trained = ltdt_jax.train.train, []
    monkeypatch.setattr(ltdt_jax.train, "train", lambda *a, **k: (trained.append(a[3]), real_train(*a, **k))[1])
    rq2.run(["--env", "toy", "--run-dir", str(tmp_path), "--shots", "3", "--settings", "none", *FAST,
             "--adapt-lr", "3e-4", "--adapt-draw", "2"])
    assert len(trained) == 1 and trained[0].name.startswith("rq2-none-adapt3-pool_hf-")
    assert load_agent(trained[0] / "checkpoints")[1].learning_rate == 3e-4
    seeds = [json.loads(p.read_text())["trajectory_seeds"] for p in (tmp_path / "data").glob("*rq2_adapt-n3-*/pool_hf/meta.json")]
    assert sorted(min(s) >= 2_020_000 for s in seeds) == [False, True]  # draw 0 (above) and draw 2
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["adapt_lr"] == 3e-4 and saved["adapt_draw"] == 2


@pytest.mark.slow  # eight trainings (31 s); rq2's adaptation runs end to end above, aligned rq1 below
def test_aligned_rq2_adapts_with_each_language_and_records_the_shots(tmp_path):
    out = aligned.run(["--env", "toy", "--run-dir", str(tmp_path), "--rq", "2", "--shots", "3", *FAST])
    saved = json.loads((tmp_path / "results.json").read_text())
    assert (saved["rq"], saved["shots"]) == (2, 3)
    assert [(r["setting"], r["evaluation"]) for r in out["rows"]] == [
        (s, kind) for s in presets.RQ2_SETTINGS for kind in ("aligned adapt & eval", "simulated-human")]


@pytest.mark.slow  # four commands on the toy run above (end to end)
def test_frequency_corrupted_aligned_difficulty_reuse_the_rq1_agents(toy_run):
    run_dir, _ = toy_run
    before = set((run_dir / "agents").iterdir())
    out = frequency.run(["--env", "toy", "--run-dir", str(run_dir), "--probabilities", "0", "1", *FAST])
    assert [r["p"] for r in out["rows"]] == [0.0, 1.0]
    # every results file records the option that changed what the teacher said (issue 36)
    assert [r["teacher_p"] for r in json.loads((run_dir / "results.json").read_text())["rows"]] == [0.0, 1.0]
    assert "teacher_p" in (run_dir / "results.csv").read_text().splitlines()[0]
    header = next(line for line in (run_dir / "summary.md").read_text().splitlines() if line.startswith("| "))
    assert " teacher_p " in header
    out = corrupted.run(["--env", "toy", "--run-dir", str(run_dir), *FAST])
    assert [r["teacher"] for r in out["rows"]] == ["empty", "empty", "disturbed"]
    with pytest.raises(error_exit.UsageError, match="--disturb-mode flip: toy has no such disturbance rule"):
        corrupted.run(["--env", "toy", "--run-dir", str(run_dir), "--disturb-mode", "flip", *FAST])
    out = aligned.run(["--env", "toy", "--run-dir", str(run_dir), *FAST])
    assert len(out["rows"]) == 10
    aligned_rows = [r for r in out["rows"] if r["evaluation"] == "aligned"]  # "none" is the silent teacher
    assert [r.get("teacher_setting") for r in aligned_rows] == [None if s == "none" else s for s in presets.RQ1_SETTINGS]
    out = difficulty.run(["--env", "toy", "--run-dir", str(run_dir), *FAST])
    assert len(out["rows"]) >= 3 and all(0 <= r["difficulty"] <= 1 for r in out["rows"])
    games = difficulty.run(["--env", "toy", "--run-dir", str(run_dir), "--configuration", "game", *FAST])
    assert len(games["rows"]) > len(out["rows"]) and all(r["configuration"].startswith("game ") for r in games["rows"])
    saved = json.loads((run_dir / "results.json").read_text())
    assert (saved["configuration"], saved["train_silence"], saved["pad_language"]) == ("game", 0.0, "masked")
    # not a table without a fit: the error says how many configurations were left out and why
    with pytest.raises(RunError, match=r"0 task configuration\(s\).*0 of them left out for want of an expert "
                                       r"path length.*try --configuration game"):
        difficulty.run(["--env", "toy", "--run-dir", str(run_dir), "--min-episodes", "1000", *FAST])
    assert set((run_dir / "agents").iterdir()) == before  # nothing was trained again
    assert_outputs(run_dir)


def test_difficulty_groups_episodes_and_leaves_no_efficiency_where_no_expert_length():
    nan = float("nan")  # the path-weighted return of a game the expert found no path in
    episodes = [dict(configuration="a", episode_seed=1, success=1.0, path_weighted_return=0.5),
                dict(configuration="a", episode_seed=2, success=0.0, path_weighted_return=nan),
                dict(configuration="b", episode_seed=3, success=0.0, path_weighted_return=nan)]
    groups = difficulty.per_configuration({"episodes": episodes})
    assert groups["a"] == {"success": 0.5, "efficiency": 0.5, "episodes": 2}
    assert groups["b"]["episodes"] == 1 and groups["b"]["efficiency"] != groups["b"]["efficiency"]  # NaN
    assert sorted(difficulty.per_configuration({"episodes": episodes}, "game")) == ["game 1", "game 2", "game 3"]


@pytest.mark.slow  # 5.7 min of the default run's 15 (2-core CPU, loaded); the toy rq1 above runs the same
# pipeline, and tests/test_messenger_*.py and test_vector_env.py check Messenger's data, language and evaluation
def test_messenger_rq1_smoke(tmp_path):
    rq1.run(["--env", "messenger", "--run-dir", str(tmp_path), "--settings", "none", "pool_hf", *FAST])
    assert_outputs(tmp_path)
    meta = json.loads(next((tmp_path / "data").glob("*/pool_hf/meta.json")).read_text())
    assert meta["env"] == "messenger" and meta["pool_split"] == "train"


@pytest.mark.parametrize("argv, message", [
    (["--env", "atari"], "unknown environment 'atari'"),
    (["--env", "toy", "--preset", "huge"], "unknown preset 'huge'; choose one of: smoke, medium, paper"),
    (["--env", "toy", "--settings", "pool_xyz"], "unknown language setting"),
    (["--env", "toy", "--eval-episodes", "0"], "--eval-episodes must be at least 1"),
    (["--env", "toy", "--adapt-lr", "0"], "--adapt-lr must be a positive learning rate, got 0.0"),
])
def test_bad_input_is_refused_before_any_work(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exit_info:
        rq1.main([*argv, "--run-dir", str(tmp_path / "never")])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("command, argv, message", [
    (rq2, ["--shots", "-1"], "--shots must be 0 (no adaptation) or more"),
    (aligned, ["--rq", "2", "--shots", "-1"], "--shots must be 0 (no adaptation) or more"),
    (rq2, ["--adapt-draw", "100"], "--adapt-draw must be in 0-99, got 100"),
])
def test_rq2_and_aligned_refuse_bad_shots_and_draws_before_any_work(tmp_path, capsys, command, argv, message):
    with pytest.raises(SystemExit):
        command.main(["--env", "toy", *argv, "--run-dir", str(tmp_path / "x")])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_the_disturb_mode_is_a_teacher_option_so_it_is_in_the_evaluation_key():
    parser = command_line.base_parser("x")
    command_line.add_teacher_args(parser)
    args = parser.parse_args(["--env", "alfworld", "--disturb-mode", "wrong_action"])
    assert teacher_options.resolve_teacher_options(args, "disturbed", None) == {"mode": "wrong_action"}
    assert teacher_options.resolve_teacher_options(args, "empty", None) == {}
    args = parser.parse_args(["--env", "alfworld"])
    assert teacher_options.resolve_teacher_options(args, "disturbed", None) == {}  # the default's key is unchanged


def test_results_record_every_teacher_option_that_changes_what_it_says():
    spec = types.SimpleNamespace(disturb_modes=("mixed", "flip"))
    llm = {"teacher": "llm", "teacher_options": {"base_url": "http://127.0.0.1:8000/v1", "model": "m", "api_key_env": "K"}}
    assert teacher_options.teacher_columns(llm, spec) == {"llm_base_url": "http://127.0.0.1:8000/v1", "llm_model": "m"}
    assert teacher_options.teacher_columns({"teacher": "disturbed", "teacher_options": {}}, spec) == {"disturb_mode": "mixed"}
    assert teacher_options.teacher_columns({"teacher": "disturbed", "teacher_options": {"mode": "flip"}}, spec) == {
        "disturb_mode": "flip"}
    assert teacher_options.teacher_columns({"teacher": "disturbed", "teacher_options": {}},
                                  types.SimpleNamespace(disturb_modes=())) == {}  # one rule: nothing to choose
    assert teacher_options.teacher_columns({"teacher": "simulated-human", "teacher_options": {}}, spec) == {}
    # rows of teachers with different options: every option is a column, empty where a row has none
    overall = {m: {"mean": 0.5, "std": 0.0, "ci95": 0.0, "n": 3} for m in ("return", "success", "path_weighted_return")}
    evaluation = {"overall": overall, "episodes": [{"return": 0.5, "success": 0.5}] * 3}
    rows = [results_files.summary_row({"condition": "a", "teacher": "empty"}, evaluation),
            results_files.summary_row({"condition": "b", "teacher": "disturbed", "disturb_mode": "flip"}, evaluation)]
    table = results_files.summary_markdown("corrupted", rows, {"env": "alfworld", "preset": "medium"}, "success")
    assert "| condition | teacher | disturb_mode | return |" in table
    assert "| a | empty |  | 0.500" in table and "| b | disturbed | flip | 0.500" in table
