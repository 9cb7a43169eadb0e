"""experiments.teach: a person teaches a trained agent live, driven here by scripted input."""
import io
import re
from pathlib import Path

import numpy as np
import pytest

from experiments import teach
from experiments.common import UsageError


@pytest.fixture(scope="module")
def toy_agent(tmp_path_factory, encoder) -> Path:
    """A tiny pool-H+F agent (two seeds) on the toy environment, in a run's agent-directory layout."""
    from envs.registry import get_spec
    from ltdt_jax.config import make_configs
    from ltdt_jax.generate import build_dataset, collect
    from ltdt_jax.train import train

    spec = get_spec("toy")
    trajectories = collect("toy", "rq1", range(150), progress=False)
    dataset = build_dataset(trajectories, "toy", "pool_hf", encoder, extra_meta={"task_set": "rq1"})
    model_cfg, train_cfg = make_configs(
        "tiny", state_shape=spec.state_shape, action_heads=spec.action_heads, lang_dim=encoder.dim,
        max_timestep=spec.max_episode_steps + 1, model_overrides=dict(embed_dim=32, dropout=0.0),
        train_overrides=dict(num_steps=100, steps_per_call=100, return_scale=spec.return_scale,
                             target_return=spec.target_return))
    agent = tmp_path_factory.mktemp("teach") / "agents" / "toy-pool_hf"
    train(model_cfg, train_cfg, dataset, agent, seeds=(0, 1), extra_meta={"agent": "toy-pool_hf"}, progress=False)
    return agent


def session(agent: Path, lines: str, *extra: str):
    out = io.StringIO()
    record = teach.run(["--env", "toy", "--checkpoint", str(agent), "--seed", "7", *extra],
                       stdin=io.StringIO(lines), stdout=out)
    return record, out.getvalue()


def test_scripted_session_shows_the_world_and_feeds_each_sentence(toy_agent, encoder):
    record, text = session(toy_agent, "Move down toward the goal.\n:expert\n\nGo left.\n:q\n")
    # the screen: map, task, prompts, the hint, the agent's choices and the end line
    assert "A" in text and "Task: Find the hidden goal square." in text
    assert text.count("The agent chooses:") == 3 and "guidance> Move down toward the goal." in text
    assert "The expert's next action:" in text and "Episode over, stopped by you" in text
    assert [s["text"] for s in record["steps"]] == ["Move down toward the goal.", "", "Go left."]
    assert record["quit"] and not record["success"]
    # each line is embedded (through the cache) and sits at the language token of its own step
    for step in record["steps"]:
        expected = encoder.encode([step["text"]])[0]
        np.testing.assert_allclose(step["lang"], expected, rtol=0, atol=0)
        np.testing.assert_allclose(step["context"]["lang"][0, 0, -1], expected, rtol=0, atol=0)
    # the context is right-aligned: the newest step last, earlier steps before it, padding masked
    last = record["steps"][-1]["context"]
    assert last["timesteps"][0, 0, -1] == 2 and last["mask"][0, 0].tolist()[-3:] == [True, True, True]
    assert last["actions"][0, 0, -1, 0] == 0  # the current action slot is empty when the policy reads it
    assert last["actions"][0, 0, -2, 0] == record["steps"][1]["action"][0]


def test_a_typed_sentence_changes_what_the_agent_sees_and_its_logits(toy_agent):
    silent, _ = session(toy_agent, "\n:q\n")
    taught, _ = session(toy_agent, "Go up, the goal is above you.\n:q\n")
    a, b = silent["steps"][0], taught["steps"][0]
    np.testing.assert_array_equal(a["context"]["states"], b["context"]["states"])  # same episode
    assert not np.allclose(a["lang"], b["lang"])
    assert np.abs(a["probs"][0] - b["probs"][0]).max() > 1e-4


def test_the_context_is_the_evaluators(toy_agent, encoder):
    """The same agent, episode and sentences through ltdt_jax.evaluate give identical inputs."""
    import jax

    from ltdt_jax.checkpoint import load_agent
    from ltdt_jax.evaluate import ModelPolicy, evaluate

    sentences = ["Head down.", "", "You went the wrong way; go right.", "Good, keep going.", "", "Left now."] * 2
    record, _ = session(toy_agent, "".join(s + "\n" for s in sentences), "--agent", "1")

    model_cfg, train_cfg, params, stats, _ = load_agent(toy_agent / "checkpoints")
    one = jax.tree_util.tree_map(lambda x: x[1:2], params)

    class Recording(ModelPolicy):
        contexts = []

        def __call__(self, context, infos):
            self.contexts.append({k: np.array(v) for k, v in context.items()})
            return super().__call__(context, infos)

    class Scripted:  # says sentences[t] at step t, as the person did
        def reset(self, num_envs, seed):
            self.t = 0

        def __call__(self, infos, last_actions, active):
            self.t += 1
            return [(sentences[self.t - 1], "")]

    policy = Recording(model_cfg, one, stats)
    evaluate("toy", policy, [7], encoder, teacher=Scripted(), target_return=train_cfg.target_return,
             return_scale=train_cfg.return_scale, context_len=model_cfg.context_len, progress=False)
    assert len(policy.contexts) == len(record["steps"]) >= 2
    for mine, theirs in zip(record["steps"], policy.contexts):
        assert set(mine["context"]) == set(theirs)
        for key in theirs:
            # the evaluator fills the action slot after its call; compare what the policy read
            np.testing.assert_array_equal(mine["context"][key], theirs[key], err_msg=key)


def test_agent_choice_selects_one_seed(toy_agent):
    first, _ = session(toy_agent, "Move right.\n:q\n", "--agent", "0")
    second, _ = session(toy_agent, "Move right.\n:q\n", "--agent", "1")
    assert not np.allclose(first["steps"][0]["probs"][0], second["steps"][0]["probs"][0])


def test_end_of_input_ends_the_episode_and_help_lists_commands(toy_agent):
    record, text = session(toy_agent, ":help\n")
    assert "(end of input)" in text and ":expert" in text and record["steps"] == [] and record["quit"]


def test_episode_runs_to_its_end_with_silence(toy_agent):
    record, text = session(toy_agent, "\n" * 20)
    assert 1 <= len(record["steps"]) <= 10 and not record["quit"]
    assert re.search(r"Episode over, (task done|not done after \d+ steps): return", text)


def test_bad_input_is_a_clear_usage_error(toy_agent, tmp_path):
    def error(*argv):
        with pytest.raises(UsageError) as err:
            teach.run(list(argv), stdin=io.StringIO(""), stdout=io.StringIO())
        return str(err.value)

    assert "unknown environment 'nowhere'" in error("--env", "nowhere", "--checkpoint", str(toy_agent))
    missing = tmp_path / "no-such-agent"
    assert "is not a directory" in error("--env", "toy", "--checkpoint", str(missing))
    assert not missing.exists()  # nothing was created on the way
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "holds no checkpoint" in error("--env", "toy", "--checkpoint", str(empty))
    assert "trained on 'toy'" in error("--env", "messenger", "--checkpoint", str(toy_agent))
    assert "pass --agent between 0 and 1" in error("--env", "toy", "--checkpoint", str(toy_agent), "--agent", "2")
    assert "unknown task set" in error("--env", "toy", "--checkpoint", str(toy_agent), "--task-set", "nope")


def test_main_turns_a_usage_error_into_exit_code_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        teach.main(["--env", "toy", "--checkpoint", str(tmp_path / "absent")])
    assert exit_.value.code == 2 and "is not a directory" in capsys.readouterr().err
