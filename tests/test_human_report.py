"""experiments.human_report: summaries of people's teaching recordings (written here by hand)."""
import html
import json

import pytest

from experiments import human_report
from experiments.error_exit import UsageError


def line(step, sentence, action, expert, reward=0.0, success=False, done=False, checkpoint="/a/checkpoints",
         agent=0, name="toy-pool_hf", seed=7):
    return {"env": "toy", "checkpoint": checkpoint, "agent": agent, "agent_name": name, "seed": seed,
            "step": step, "state": [0.0, 0.0], "sentence": sentence, "action": [action],
            "expert_action": None if expert is None else [expert], "top": [], "reward": reward,
            "success": success, "done": done, "time": "2025-01-01T00:00:00.000+00:00"}


def write(folder, name, lines):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text("".join(json.dumps(x) + "\n" for x in lines))


def test_report_scores_agents_and_sorts_sentences_by_step_kind(tmp_path):
    write(tmp_path, "toy-seed7-a.jsonl", [
        line(0, "Go down to the goal.", 1, 1),                      # first step; the agent was right
        line(1, "Good, keep going.", 2, 1),                          # on track; then a mistake
        line(2, "No, go down.", 1, 1, reward=1.0, success=True, done=True),  # after a mistake
    ])
    write(tmp_path, "toy-seed8-b.jsonl", [line(0, "", 3, 0, seed=8), line(1, "", 0, 0, seed=8)])  # closed early
    write(tmp_path, "toy-seed9-c.jsonl", [line(0, "Up.", 0, 0, checkpoint="/b/checkpoints", name="toy-none", reward=0.5)])
    text = human_report.report(human_report.read_episodes(tmp_path))
    assert "3 episode(s), 6 step(s)." in text
    assert "| toy-pool\\_hf | 0 | /a/checkpoints | 2 | 1 | 0.50 | 0.500 |" in text  # "_" escaped for Markdown
    assert "| toy-none | 0 | /b/checkpoints | 1 | 0 | 0.00 | 0.500 |" in text
    assert "mean words per sentence (silent steps left out): 3.00" in text  # (5 + 3 + 3 + 1) / 4
    assert "silent steps: 2 of 6 (33%)" in text
    assert '| first step | 3 | 1 | "Go down to the goal." (1); "Up." (1) |' in text
    assert '| on track | 1 | 0 | "Good, keep going." (1) |' in text
    assert '| after a mistake | 2 | 1 | "No, go down." (1) |' in text


def test_multi_head_actions_compare_whole_rows_and_unknown_experts_have_their_kind(tmp_path):
    first = dict(line(0, "Pick it up.", 0, 0), action=[2, 5], expert_action=[2, 5])
    second = dict(line(1, "Careful.", 0, 0), action=[2, 4], expert_action=[2, 5])
    third = dict(line(2, "Other one.", 0, None))
    fourth = line(3, "Hm.", 0, 0)
    write(tmp_path, "alf.jsonl", [first, second, third, fourth])
    text = human_report.report(human_report.read_episodes(tmp_path))
    assert '| on track | 1 | 0 | "Careful." (1) |' in text
    assert '| after a mistake | 1 | 0 | "Other one." (1) |' in text
    assert '| expert unknown | 1 | 0 | "Hm." (1) |' in text


def test_steps_taught_after_an_expert_hint_are_counted(tmp_path):
    write(tmp_path, "x.jsonl", [dict(line(0, "Down.", 1, 1), hints=["The expert's next action: down."]),
                                dict(line(1, "", 1, 1), hints=[]), line(2, "", 1, 1)])  # the last: an older recording
    assert "- steps taught after asking for the expert's hint: 1 of 3" in human_report.report(
        human_report.read_episodes(tmp_path))


def test_a_pipe_in_a_sentence_keeps_the_table_whole(tmp_path):
    write(tmp_path, "x.jsonl", [line(0, "left | right", 0, 0)])
    assert '"left \\| right" (1)' in human_report.report(human_report.read_episodes(tmp_path))


def test_bad_folders_and_lines_are_named(tmp_path):
    with pytest.raises(UsageError, match="does not exist"):
        human_report.read_episodes(tmp_path / "absent")
    with pytest.raises(UsageError, match=r"no recordings \(\*\.jsonl\) in .*--record-dir"):
        human_report.read_episodes(tmp_path)
    write(tmp_path, "good.jsonl", [line(0, "", 0, 0)])
    (tmp_path / "torn.jsonl").write_text(json.dumps(line(0, "", 0, 0)) + "\n" + '{"env": "toy", "chec')
    with pytest.raises(UsageError, match=r"torn\.jsonl line 2 is not valid JSON"):
        human_report.read_episodes(tmp_path)
    (tmp_path / "torn.jsonl").write_text(json.dumps({"step": 0}) + "\n")
    with pytest.raises(UsageError, match=r"torn\.jsonl line 1 lacks env, checkpoint"):
        human_report.read_episodes(tmp_path)


def test_command_prints_markdown_and_writes_out(tmp_path, capsys):
    write(tmp_path / "rec", "x.jsonl", [line(0, "Go.", 0, 0, success=True, reward=1.0, done=True)])
    human_report.main([str(tmp_path / "rec"), "--out", str(tmp_path / "out" / "report.md")])
    printed = capsys.readouterr().out
    assert printed.startswith("# Teaching recordings") and (tmp_path / "out" / "report.md").read_text() == printed
    with pytest.raises(SystemExit) as exit_:
        human_report.main([str(tmp_path / "empty")])
    assert exit_.value.code == 2 and "does not exist" in capsys.readouterr().err


# What a person can type on the page: line and paragraph separators, NEL, control and escape
# characters, bidirectional overrides, emoji (with a joiner), markup.
ODD_SENTENCES = ["left\u2028right", "one\u2029two", "next\u0085line", "tab\there\x00nul\x7fdel",
                 "\x1b[31mred\x1b[0m \x1b]8;;http://127.0.0.1:9/\x07link\x1b]8;;\x07", "abc\u202edcba",
                 "well done 😀👍🏽 👩‍💻", "inner\nnewline\rreturn"]
MARKUP = ['<img src="http://127.0.0.1:9/html.png">', "![x](http://127.0.0.1:9/md.png)", "*bold* `code` [l](http://y)",
          "$x^2$ ~~gone~~ &amp; a | b \\ c"]


def test_every_sentence_the_recorder_writes_reads_back_whole(tmp_path):
    """EpisodeRecorder's own lines (JSON keeps U+2028, U+2029 and U+0085 raw) read back one per step."""
    from experiments.teaching_session import EpisodeRecorder

    recorder = EpisodeRecorder(tmp_path, "toy", 7)
    sentences = ODD_SENTENCES + MARKUP
    for t, sentence in enumerate(sentences):
        recorder.write(line(t, sentence, 0, 0))
    recorder.close()
    assert "\u2028" in recorder.path.read_text(encoding="utf-8")  # written as typed, not escaped
    (episode,) = human_report.read_episodes(tmp_path)
    assert [x["sentence"] for x in episode] == sentences and [x["step"] for x in episode] == list(range(len(sentences)))


def test_the_report_shows_typed_text_as_text_in_markdown_and_the_terminal(tmp_path, capsys):
    markdown_it = pytest.importorskip("markdown_it", reason="renders the report as a Markdown viewer would")
    write(tmp_path, "x.jsonl", [line(t, s, 0, 0) for t, s in enumerate(ODD_SENTENCES + MARKUP)])
    human_report.main([str(tmp_path), "--out", str(tmp_path / "report.md")])
    printed = capsys.readouterr().out
    assert printed == (tmp_path / "report.md").read_text(encoding="utf-8")
    # nothing that moves the terminal's cursor, starts an escape sequence, ends a line or reorders text
    for char in "\x1b\x00\x07\x7f\r\u2028\u2029\u0085\u202e":
        assert char not in printed, repr(char)
    assert "\\\\u2028" in printed and "\\\\u001b\\[31mred" in printed  # shown, as visible escapes
    assert "😀👍🏽 👩‍💻" in printed  # emoji stay as typed
    rendered = markdown_it.MarkdownIt("commonmark").enable("table").render(printed)
    assert "<img" not in rendered and "<a " not in rendered and "<em>" not in rendered and "<code>" not in rendered
    shown = html.unescape(rendered)
    for sentence in MARKUP:  # every character typed is shown, in one table cell
        assert f'"{sentence}"' in shown, sentence
    assert '"left\\u2028right"' in shown
