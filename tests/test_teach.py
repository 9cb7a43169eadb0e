"""experiments.teach: a person teaches a trained agent live, driven here by scripted input."""
import io
import re
from pathlib import Path

import numpy as np
import pytest

from experiments import teach, teaching_display, teaching_session
from experiments.error_exit import UsageError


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

    from ltdt_jax.agent import load_agent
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


def args_for(agent: Path, *extra: str):
    return teach.parse(["--env", "toy", "--checkpoint", str(agent), *extra])


def test_the_session_records_each_step_on_disk_before_step_returns(toy_agent, tmp_path, monkeypatch):
    import json
    import os

    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    session = teaching_session.TeachingSession(args_for(toy_agent, "--record-dir", str(tmp_path / "rec")))
    view = session.start(7)
    assert view.t == 0 and view.last_action is None and not list((tmp_path / "rec").glob("*"))  # nothing yet
    sentences = ["Go down.", "", "Wrong way, go right."]
    for t, sentence in enumerate(sentences):
        expert = session.info["expert_action"]
        session.step(sentence)
        files = list((tmp_path / "rec").glob("*.jsonl"))
        assert len(files) == 1 and files[0].name.startswith("toy-seed7-")
        lines = [json.loads(x) for x in files[0].read_text().splitlines()]  # read back by another handle
        assert len(lines) == t + 1
        line = lines[-1]
        assert (line["step"], line["sentence"], line["seed"], line["env"]) == (t, sentence, 7, "toy")
        assert line["expert_action"] == [int(expert)] and line["action"] == session.steps[-1]["action"].tolist()
        assert line["checkpoint"] == str(toy_agent.joinpath("checkpoints").resolve()) and line["agent"] == 0
        assert line["state"] == np.asarray(session.steps[-1]["context"]["states"][0, 0, -1]).tolist()
        assert [name for name, _ in line["top"]][0] == line["action_text"] and len(line["top"]) == 3
        probs = [p for _, p in line["top"]]
        assert probs == sorted(probs, reverse=True) and 0 < sum(probs) <= 1 + 1e-6
        assert line["return"] == sum(x["reward"] for x in lines) and "time" in line
        if session.done:
            break
    assert len(synced) >= len(lines)  # every line was fsynced
    # a new episode is a new file
    session.start(8)
    session.step("")
    assert sorted(p.name.split("-")[1] for p in (tmp_path / "rec").glob("*.jsonl")) == ["seed7", "seed8"]
    session.close()


def test_the_terminal_and_a_direct_session_step_the_same(toy_agent):
    """The terminal loop is the session: the same sentences give the same actions and probabilities."""
    sentences = ["Head down.", "", "Go right."]
    record, _ = session(toy_agent, "".join(s + "\n" for s in sentences) + ":q\n")
    direct = teaching_session.TeachingSession(args_for(toy_agent, "--seed", "7"))
    direct.start(7)
    for mine, sentence in zip(record["steps"], sentences):
        if direct.done:
            break
        theirs = direct.step(sentence)
        np.testing.assert_array_equal(mine["action"], theirs["action"])
        np.testing.assert_allclose(mine["probs"][0], theirs["probs"][0], rtol=0, atol=0)
    assert direct.done or len(direct.steps) == len(record["steps"])


def test_a_finished_episode_takes_no_more_steps(toy_agent):
    session_ = teaching_session.TeachingSession(args_for(toy_agent, "--max-steps", "2"))
    session_.start(7)
    session_.step("")
    session_.step("")
    assert session_.observe().done
    with pytest.raises(RuntimeError, match="the episode is over"):
        session_.step("")


def test_a_terminal_recording_reads_back_in_the_human_report(toy_agent, tmp_path):
    from experiments import human_report

    record, text = session(toy_agent, "Go down.\n\n:q\n", "--record-dir", str(tmp_path))
    assert f"Recorded in {record['recording']}" in text
    report = human_report.run([str(tmp_path)])
    assert "| toy-pool\\_hf | 0 |" in report and "silent steps: 1 of 2 (50%)" in report
    assert '"Go down." (1)' in report


def test_web_flags_need_no_env_and_warn_only_beyond_loopback():
    from experiments.teach_web import host_warning, is_loopback

    args = teach.parse(["--web"])
    assert args.env is None and args.host == "127.0.0.1" and args.record_dir == teach.DEFAULT_WEB_RECORD_DIR
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5") and not is_loopback("example.org")
    assert host_warning(args) is None
    wide = teach.parse(["--web", "--host", "0.0.0.0", "--port", "8000"])
    assert "--host 0.0.0.0 serves the page beyond this machine" in host_warning(wide) and "8000" in host_warning(wide)
    with pytest.raises(UsageError, match="--env is required"):
        teach.parse(["--checkpoint", "x"])
    with pytest.raises(UsageError, match="--port must be between"):
        teach.parse(["--web", "--port", "0"])


def test_a_messenger_session_shows_its_grid_as_a_picture():
    """The page shows ``View.image``: for Messenger, the env's picture of its grid (a session
    without a trained agent: observe() needs only the episode's state)."""
    from envs.messenger import SPEC
    from envs.messenger.render import HEIGHT, WIDTH
    from experiments.presets import EVAL_ENV_KWARGS

    env = SPEC.make_env(**dict(SPEC.tasks["rq1"].env_kwargs, **EVAL_ENV_KWARGS.get("messenger", {})))
    obs, info = env.reset(seed=teach.EVAL_SEED_OFFSET)
    assert np.array_equal(teaching_display.image_of(env, obs), env.render_rgb())
    live = teaching_session.TeachingSession.__new__(teaching_session.TeachingSession)  # skip loading an agent
    live.env, live.obs, live.info, live.steps, live.max_steps = env, obs, info, [], 50
    live.last_action, live.last_top, live.reward, live.episode_return = None, [], 0.0, 0.0
    live.success, live.ended, live.stopped = False, False, False
    view = live.observe()
    assert view.image is not None and view.image.shape == (HEIGHT, WIDTH, 3) and view.image.dtype == np.uint8
    assert view.picture == env.render_text()
    live.obs, _, _, _, live.info = env.step(4)
    assert np.array_equal(live.observe().image, env.render_rgb())


def test_an_unusable_recording_folder_is_refused_before_any_work(toy_agent, tmp_path, monkeypatch, capsys):
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder")
    loaded = []
    monkeypatch.setattr(teaching_session, "load_teachable", lambda *a: loaded.append(a))  # must not be reached
    for record_dir, reason in ((a_file, "it is a file, not a folder"), (a_file / "sub", "Not a directory")):
        with pytest.raises(SystemExit) as exit_:
            teach.main(["--env", "toy", "--checkpoint", str(toy_agent), "--record-dir", str(record_dir)])
        err = capsys.readouterr().err
        assert exit_.value.code == 2 and err == (f"error: --record-dir {record_dir} cannot hold recordings ({reason}); "
                                                 "pass a folder you can write to\n")
    assert not loaded


def test_a_start_that_cannot_record_leaves_the_episode_in_progress(toy_agent, tmp_path):
    record_dir = tmp_path / "rec"
    session = teaching_session.TeachingSession(args_for(toy_agent, "--record-dir", str(record_dir)))
    session.start(7)
    session.step("Go down.")
    (path,) = record_dir.glob("*.jsonl")
    path.rename(tmp_path / "kept.jsonl")
    record_dir.rmdir()
    record_dir.write_text("now a file")  # the folder is gone: a new episode could not be saved
    with pytest.raises(teaching_session.UnusableRecordFolder, match="it is a file"):
        session.start(8)
    assert session.seed == 7 and len(session.steps) == 1 and not session.done  # the episode goes on
    session.close()


def test_a_failed_write_stops_the_episode_and_keeps_what_was_saved(toy_agent, tmp_path, monkeypatch):
    import errno
    import json
    import os

    session = teaching_session.TeachingSession(args_for(toy_agent, "--record-dir", str(tmp_path)))
    session.start(7)
    session.step("Go down.")
    real_fsync = os.fsync

    def full_disk(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(teaching_session.RecordingFailed) as err:
        session.step("Left.")
    monkeypatch.setattr(os, "fsync", real_fsync)
    (path,) = tmp_path.glob("*.jsonl")
    assert str(err.value) == (f"could not write step 1 to the recording {path} (No space left on device); the "
                              "episode was stopped with its 1 earlier step(s) saved there: make room or choose "
                              "another recording folder, then start a new episode")
    assert session.done and session.observe().stopped and session.recorder is None
    with pytest.raises(RuntimeError, match="the episode is over"):
        session.step("Up.")  # the agent acts no more
    assert json.loads(path.read_text().split("\n")[0])["sentence"] == "Go down."
    session.close()


def test_expert_hints_are_recorded_with_the_step_they_preceded(toy_agent, tmp_path):
    import json

    _, text = session(toy_agent, ":expert\nGo down.\n\n:q\n", "--record-dir", str(tmp_path))
    (path,) = tmp_path.glob("*.jsonl")
    lines = [json.loads(x) for x in path.read_text().split("\n") if x]
    assert lines[0]["hints"] and lines[0]["hints"][0].startswith("The expert's next action:")
    assert lines[0]["hints"][0] in text and lines[1]["hints"] == []


def test_the_toy_world_shows_its_hidden_goal_once_the_episode_is_over(toy_agent):
    live = teaching_session.TeachingSession(args_for(toy_agent))
    live.start(7)
    assert "G" not in live.observe().picture
    live.step("")
    live.stop()
    view = live.observe()
    goal_row, goal_col = (int(x) for x in live.env.goal)
    rows = view.picture.split("\n")
    assert view.done and view.stopped and rows[goal_row].split(" ")[goal_col] in ("G", "A")
    assert rows[-1] in ("(G: the hidden goal, shown now that the episode is over)", "(A is on the hidden goal)")
    live.close()


def test_agents_under_runs_are_found(toy_agent, tmp_path):
    import shutil

    shutil.copytree(toy_agent, tmp_path / "rq1-toy-smoke" / "agents" / "toy-pool_hf-abc")
    (tmp_path / "rq1-toy-smoke" / "agents" / "half-made").mkdir()  # no checkpoint: not listed
    (tmp_path / "teach-recordings").mkdir()
    assert teaching_session.find_agents(tmp_path) == [tmp_path / "rq1-toy-smoke" / "agents" / "toy-pool_hf-abc"]
    assert teaching_session.find_agents(tmp_path / "absent") == []


def test_the_front_ends_refuse_bad_input_before_importing_jax():
    """Both front ends import the session model at the top; JAX comes only with an agent."""
    import subprocess
    import sys

    code = ("import sys, experiments.teach, experiments.teach_web\n"
            "try:\n    experiments.teach.main(['--env', 'nowhere', '--checkpoint', 'x'])\n"
            "except SystemExit as e:\n    print(e.code, 'jax' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["2", "False"], done.stderr


def test_a_sentence_utf8_cannot_store_is_recorded_as_it_was_embedded(toy_agent, tmp_path):
    """A browser can send a lone surrogate; it becomes "?" in the sentence embedded and recorded."""
    import json

    live = teaching_session.TeachingSession(args_for(toy_agent, "--record-dir", str(tmp_path)))
    live.start(7)
    assert live.step("left \ud800 right")["text"] == "left ? right"
    (path,) = tmp_path.glob("*.jsonl")
    assert json.loads(path.read_text(encoding="utf-8"))["sentence"] == "left ? right"
    live.close()
