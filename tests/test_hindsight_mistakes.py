"""experiments.hindsight_mistakes: the HomeGrid hindsight study (probes, contexts, scoring, the CLI)."""
import json

import numpy as np
import pytest

from envs.homegrid import SPEC
from envs.homegrid.world import DROP, OPEN_ACTIONS, OPPOSITE_MOVE, PICKUP
from experiments import hindsight_mistakes as hm
from experiments.error_exit import UsageError
from experiments.presets import EVAL_SEED_OFFSET

ENV_KWARGS = dict(SPEC.tasks["rq1"].env_kwargs)


@pytest.fixture(scope="module")
def probes():
    return hm.draw_probes(SPEC, hm.MISTAKES, 4, EVAL_SEED_OFFSET, ENV_KWARGS)


def test_bad_input_is_a_clear_usage_error():
    with pytest.raises(UsageError, match="only in HomeGrid.*use --env homegrid"):
        hm.parse(["--env", "toy"])
    with pytest.raises(UsageError, match="unknown environment 'nowhere'.*homegrid only"):
        hm.parse(["--env", "nowhere"])
    with pytest.raises(UsageError, match="unknown mistake type"):
        hm.parse(["--mistakes", "navigation", "juggling"])
    with pytest.raises(UsageError, match="--runs must be at least 1"):
        hm.parse(["--runs", "0"])
    with pytest.raises(UsageError, match="unknown preset"):
        hm.parse(["--preset", "huge"])


def test_main_exits_with_code_2_on_another_environment(capsys):
    with pytest.raises(SystemExit) as exit_:
        hm.main(["--env", "messenger"])
    assert exit_.value.code == 2 and "HomeGrid" in capsys.readouterr().err


def test_probes_make_the_mistake_asked_for_after_expert_steps(probes):
    assert [p.mistake for p in probes] == [k for k in hm.MISTAKES for _ in range(4)]
    for p in probes:
        assert len(p.actions) == p.n + 1 and p.actions[-1] == p.mistake_action
        assert len(p.states) == len(p.infos) == p.n + 2 and len(p.rewards) == p.n + 1
        # the history up to the mistake is the expert's own actions
        assert p.actions[:-1] == [info["expert_action"] for info in p.infos[:p.n]]
        intended = p.infos[p.n]["expert_action"]  # what the expert would have done instead
        if p.mistake == "navigation":
            assert p.mistake_action == OPPOSITE_MOVE[intended] and p.hindsight_key == "wrong_way"
        elif p.mistake == "pick_drop":
            assert (intended, p.mistake_action) in ((PICKUP, DROP), (DROP, PICKUP))
            assert p.hindsight_key in ("drop_instead_of_pick", "pick_instead_of_drop")
        else:
            assert intended in OPEN_ACTIONS and p.mistake_action in OPEN_ACTIONS and p.mistake_action != intended
            assert p.hindsight_key == "wrong_bin_action"
        assert p.expert_action == p.infos[-1]["expert_action"] is not None
    # the same arguments draw the same probes
    again = hm.draw_probes(SPEC, ["bin"], 4, EVAL_SEED_OFFSET, ENV_KWARGS)
    assert [(p.seed, p.n, p.mistake_action) for p in again] == [(p.seed, p.n, p.mistake_action)
                                                               for p in probes if p.mistake == "bin"]


def test_probe_contexts_are_the_evaluators(probes, encoder):
    """Replaying each probe through ltdt_jax.evaluate (a scripted policy, the template-H teacher)
    shows the policy exactly the context the study builds at the scoring step."""
    from ltdt_jax.evaluate import evaluate
    from ltdt_jax.teachers import make_teacher

    K, target, scale = 4, SPEC.target_return, SPEC.return_scale
    teacher = make_teacher("aligned", SPEC, setting="template_h")
    mine, words = hm.probe_contexts(probes, SPEC, encoder, teacher, K, target, scale, "join", "aligned")

    class Scripted:
        num_agents = 1
        seen = {}

        def __call__(self, context, infos):
            t = int(context["timesteps"][0, 0, -1])
            out = []
            for b, info in enumerate(infos):
                actions = probes[b].actions
                if t == len(actions):
                    self.seen[b] = {k: np.array(v[0, b]) for k, v in context.items()}
                out.append([actions[t] if t < len(actions) else (info["expert_action"] or 0)])
            return np.array(out)

    policy = Scripted()
    evaluate("homegrid", policy, [p.seed for p in probes], encoder, teacher=teacher, env_kwargs=ENV_KWARGS,
             target_return=target, return_scale=scale, context_len=K,
             max_steps=max(len(p.actions) for p in probes) + 1, progress=False)
    assert sorted(policy.seen) == list(range(len(probes)))
    for b, theirs in policy.seen.items():
        for key, value in theirs.items():
            np.testing.assert_array_equal(mine[key][b], value, err_msg=f"probe {b}, {key}")
    # the last language token is the template comment on the mistake
    for p, w, lang in zip(probes, words, mine["lang"]):
        assert w == teacher.pool.template_text(p.infos[-1]["hindsight"])
        np.testing.assert_array_equal(lang[-1], encoder.encode([w])[0])


def test_mistake_only_history_and_the_no_language_agent(probes, encoder):
    from ltdt_jax.teachers import make_teacher

    empty = encoder.encode([""])[0]
    quiet, words = hm.probe_contexts(probes, SPEC, encoder, make_teacher("aligned", SPEC, setting="template_h"),
                                     4, 1.5, 1.0, "join", "mistake_only")
    silent, none_words = hm.probe_contexts(probes, SPEC, encoder, make_teacher("aligned", SPEC, setting="none"),
                                           4, 1.5, 1.0, "join", "aligned")
    assert all(w for w in words) and none_words == [""] * len(probes)
    np.testing.assert_array_equal(silent["lang"][silent["mask"]], np.broadcast_to(empty, silent["lang"][silent["mask"]].shape))
    earlier = quiet["mask"].copy()
    earlier[:, -1] = False
    np.testing.assert_array_equal(quiet["lang"][earlier], np.broadcast_to(empty, quiet["lang"][earlier].shape))
    assert not np.allclose(quiet["lang"][:, -1], empty)
    # both agents see the same states, actions and returns-to-go
    for key in ("states", "actions", "rtg", "timesteps", "mask"):
        np.testing.assert_array_equal(quiet[key], silent[key])


@pytest.mark.slow  # many policy compilations (11 s on a fresh machine; CI's slow step)
def test_next_actions_chunks_and_pads_without_changing_answers(probes, encoder):
    """An untrained two-seed model: chunked, padded calls equal one call per probe."""
    import jax

    from envs.homegrid.render import sprite_atlas
    from ltdt_jax import model as ltdt_model
    from ltdt_jax.config import make_configs
    from ltdt_jax.evaluate import ModelPolicy
    from ltdt_jax.teachers import make_teacher

    cfg, _ = make_configs("tiny", state_shape=SPEC.state_shape, action_heads=SPEC.action_heads, lang_dim=encoder.dim,
                          max_timestep=SPEC.max_episode_steps + 1,
                          model_overrides=dict(state_encoder="tiles", cnn_channels=(4, 8), cnn_hidden=16))
    params = jax.vmap(lambda k: ltdt_model.init_params(k, cfg))(jax.random.split(jax.random.key(0), 2))
    atlas = sprite_atlas()
    P = atlas.shape[1]
    shape = (SPEC.state_shape[0] * P, SPEC.state_shape[1] * P, 3)
    stats = {"mean": np.full(shape, 100.0, np.float32), "std": np.full(shape, 60.0, np.float32), "atlas": atlas}
    policy = ModelPolicy(cfg, params, stats)
    contexts, _ = hm.probe_contexts(probes, SPEC, encoder, make_teacher("aligned", SPEC, setting="template_h"),
                                    cfg.context_len, 1.5, 1.0, "join", "aligned")
    chunked = hm.next_actions(policy, contexts, chunk=5)
    whole = hm.next_actions(policy, contexts, chunk=len(probes))
    assert chunked.shape == (2, len(probes)) and chunked.min() >= 0 and chunked.max() < SPEC.action_heads[0]
    np.testing.assert_array_equal(chunked, whole)


def test_summary_statistics_of_correct_answers():
    correct = np.array([[1, 1, 0, 0], [1, 1, 1, 0]], bool)  # seeds score 50% and 75%
    s = hm.summarise_correct(correct)
    assert s["correct_mean"] == pytest.approx(62.5) and s["per_seed"] == [50.0, 75.0]
    assert s["correct_std"] == pytest.approx(np.std([50, 75], ddof=1))
    assert s["correct_binomial_se"] == pytest.approx(100 * np.sqrt(0.625 * 0.375 / 8))


@pytest.mark.slow  # the whole command twice (18 s); its probes are checked above in the default run
def test_smoke_run_writes_every_output_and_resumes(tmp_path):
    """The whole command on its smallest setting; a second run reuses every stage."""
    argv = ["--preset", "smoke", "--trajectories", "8", "--train-steps", "5", "--seeds", "0", "--runs", "3",
            "--run-dir", str(tmp_path), "--no-progress"]
    first = hm.run(argv)
    for name in ("results.json", "results.csv", "episodes.csv", "summary.md", "figure.png", "config.json"):
        assert (tmp_path / name).is_file(), name
    rows = first["rows"]
    assert [(r["mistake"], r["agent"]) for r in rows] == [(k, s) for k in hm.MISTAKES for s in hm.SETTINGS]
    assert all(0 <= r["correct_mean"] <= 100 and r["probes"] == 3 for r in rows)
    results = json.loads((tmp_path / "results.json").read_text())
    assert len(results["episodes"]) == 2 * 3 * 3  # settings x mistakes x runs, one seed
    # the protocol, as every command's results.json records it
    protocol = {"eval_task_sets": {}, "train_silence": 0.0, "part_drop": 0.0, "pad_language": "masked",
                "readout": "language", "state_norm": "data", "adapt_lr": None, "eval_pool": str(SPEC.pool_path)}
    assert {k: results.get(k) for k in protocol} == protocol
    summary = (tmp_path / "summary.md").read_text()
    assert "| Navigation |" in summary and "Template Hindsight" in summary and "37.6 ± 0.3" in summary
    # the template-H agent heard the comment on its mistake; the no-language agent heard nothing
    for e in results["episodes"]:
        assert bool(e["language"]) == (e["agent"] == "template_h")
    stamps = {p: p.stat().st_mtime_ns for p in tmp_path.glob("agents/*/DONE")}
    second = hm.run(argv)
    assert json.dumps(second["rows"]) == json.dumps(rows)  # (json: the one-seed CI is NaN, never equal to itself)
    assert {p: p.stat().st_mtime_ns for p in tmp_path.glob("agents/*/DONE")} == stamps
