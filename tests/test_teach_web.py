"""The teaching page in a real headless chromium, on a stranger's path: pick the toy agent from the
list of agents found under runs/, teach a whole episode (markup and odd characters included), read
the transcript, recover from a wrong path without losing the episode in progress; and the page's
answers to a full disk and an unusable recording folder. Every message the test triggers is
checked whole. Skipped where the browser is missing."""
import http.server
import importlib.util
import json
import re
import shutil
import threading

import pytest

from experiments import teach, teaching_session
from experiments.plain_text import printable
from experiments.screenshot_teach import (browser_missing, click, fill, free_port, headless_chromium, pick,
                                          served_page, wait_for_text)
from experiments.teach_web import READY

# gradio takes 8 s to import: found, not imported, here (every test process collects this file)
if importlib.util.find_spec("gradio") is None:
    pytest.skip("the page needs gradio (pip install -e '.[ui]')", allow_module_level=True)
if browser_missing():
    pytest.skip(browser_missing(), allow_module_level=True)
from selenium.webdriver.common.by import By  # noqa: E402  (selenium exists: checked above)

LAYOUT = "runs/<command>-<env>-<preset>/agents/<name>"
# The text of a message, without gradio's "processing" overlay beside it.
STATUS, HINT, TRANSCRIPT = "#status .html-container", "#hint-text .html-container", "#transcript .html-container"


@pytest.fixture
def runs(toy_agent, tmp_path):
    """A runs/ folder holding the toy agent where a run puts it, beside a recordings folder."""
    agent = tmp_path / "runs" / "rq1-toy-smoke" / "agents" / "toy-pool_hf-0123abcd"
    shutil.copytree(toy_agent, agent)
    (tmp_path / "runs" / "teach-recordings").mkdir()
    return agent


@pytest.fixture
def watched_server():
    """A web server on 127.0.0.1 that counts the requests it gets (a sentence must make none)."""
    requests = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            requests.append(self.path)
            self.send_response(404)
            self.end_headers()

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}", requests
    server.shutdown()


def page_args(runs_dir, record_dir):
    return teach.parse(["--web", "--runs", str(runs_dir), "--seed", "7", "--record-dir", str(record_dir),
                        "--port", str(free_port())])


def text(driver, css):
    return driver.find_element(By.CSS_SELECTOR, css).text


def recorded(path):
    return [json.loads(x) for x in path.read_text(encoding="utf-8").split("\n") if x]


@pytest.mark.slow  # end to end in a browser, 18 s (CI's slow step); the page's refusals are checked below
def test_a_stranger_picks_an_agent_teaches_an_episode_and_recovers_from_a_wrong_path(runs, tmp_path, watched_server):
    url_base, requests = watched_server
    record_dir = tmp_path / "recordings"
    sentences = [f'<img src="{url_base}/html.png"> ![x]({url_base}/md.png) Go *down*.',
                 "left\u2028right \x1b[31mno\x1b[0m", "well done 😀", ""]
    with served_page(page_args(runs.parents[2], record_dir)) as url, headless_chromium() as driver:
        driver.get(url)
        assert wait_for_text(driver, STATUS, "Pick an agent") == READY
        click(driver, "step")
        assert wait_for_text(driver, STATUS, "Error") == "Error: No episode is running: pick an agent and press Start."
        click(driver, "start")  # nothing chosen yet
        assert wait_for_text(driver, STATUS, "No agent chosen") == (
            f"Error: No agent chosen. Pick one from the list of agents found under {runs.parents[2]}, or type the "
            f"folder of a trained agent ({LAYOUT}).")

        pick(driver, "agents", str(runs))
        box = driver.find_element(By.CSS_SELECTOR, "#checkpoint textarea, #checkpoint input")
        assert box.get_attribute("value") == str(runs)  # picking fills the box
        click(driver, "start")
        status = wait_for_text(driver, STATUS, "Teaching agent")
        match = re.fullmatch(r"Teaching agent 0 \(toy-pool_hf\) on toy, episode seed 7\. Each step is saved in "
                             r"(.+/toy-seed7-[0-9T.]+Z\.jsonl)\.", status)
        assert match, status
        assert "A" in text(driver, "#world") and "G" not in text(driver, "#world")  # the goal is hidden
        assert text(driver, "#choice") == "Step 0 — task: Find the hidden goal square."

        click(driver, "hint")
        hint = wait_for_text(driver, HINT, "The expert's next action:")
        t = 0
        while True:  # teach the whole episode: the sentences, then silence until it ends
            sentence = sentences[min(t, len(sentences) - 1)]
            fill(driver, "sentence", sentence)
            click(driver, "step")
            status = wait_for_text(driver, STATUS, f"Step {t}:")
            (path,) = record_dir.glob("toy-seed7-*.jsonl")
            lines = recorded(path)
            assert len(lines) == t + 1 and lines[-1]["sentence"] == sentence.strip()  # saved before the page answered
            said = f'you said "{printable(sentence)}"' if sentence else "silence"
            expected = f"Step {t}: {said}; the agent did {lines[-1]['action_text']}."
            if lines[-1]["done"]:
                expected += (f" Episode over: return {lines[-1]['return']:g}, success {lines[-1]['success']}, "
                             f"{t + 1} steps. Saved in {path}. Press Start for another.")
            assert status == expected
            assert text(driver, HINT) == ""  # a step clears the old hint
            if lines[-1]["done"]:
                break
            t += 1
        assert str(path) == match.group(1)
        assert lines[0]["hints"] == [hint] and all(line["hints"] == [] for line in lines[1:])

        # the transcript: one row per step, what was said (as typed), what the agent did, its reward
        rows = [[cell.text for cell in row.find_elements(By.CSS_SELECTOR, "td, th")]
                for row in driver.find_elements(By.CSS_SELECTOR, "#transcript tr")]
        assert rows[0] == ["step", "you said", "agent did", "reward", "hint seen"]
        assert rows[1:] == [[str(x["step"]), printable(x["sentence"]) or "(silence)", x["action_text"],
                             f"{x['reward']:g}", "yes" if x["hints"] else ""] for x in lines]
        assert f'{sentences[0]}' in text(driver, TRANSCRIPT)  # markup shown as the characters typed
        assert driver.find_elements(By.CSS_SELECTOR, "#transcript img, #status img") == []
        world = text(driver, "#world")
        assert ("G" in world) != lines[-1]["success"]  # once over, the toy world shows where the goal was
        click(driver, "step")
        assert wait_for_text(driver, STATUS, "is over") == "The episode is over; press Start for a new one."

        # a second episode, then a wrong path: the error is whole and the episode goes on
        fill(driver, "seed", "8")
        click(driver, "start")
        wait_for_text(driver, STATUS, "episode seed 8")
        fill(driver, "sentence", "Go up.")
        click(driver, "step")
        wait_for_text(driver, STATUS, "Step 0:")
        wrong = tmp_path / "no-such-agent"
        fill(driver, "checkpoint", str(wrong))
        click(driver, "start")
        assert wait_for_text(driver, STATUS, "Error") == (
            f"Error: {wrong} is not a folder. Pick an agent from the list, or type the folder of a trained agent "
            f"({LAYOUT}) or its checkpoints/ folder. The episode in progress goes on.")
        assert text(driver, "#choice").startswith("Step 1 — task:")  # still showing the running episode
        empty = tmp_path / "empty"
        empty.mkdir()
        fill(driver, "checkpoint", str(empty))
        click(driver, "start")
        assert wait_for_text(driver, STATUS, "holds no trained agent") == (
            f"Error: {empty} holds no trained agent (no numbered checkpoint folder in it or in {empty}/checkpoints). "
            "Pick an agent from the list, or train one first (python -m experiments.rq1). "
            "The episode in progress goes on.")
        pick(driver, "agents", str(runs))
        fill(driver, "agent-index", "5")
        click(driver, "start")
        assert wait_for_text(driver, STATUS, "agent number") == (
            "Error: That checkpoint holds 2 agent(s) (training seeds [0, 1]): choose an agent number between 0 "
            "and 1. The episode in progress goes on.")
        fill(driver, "sentence", "")
        click(driver, "step")  # the episode of seed 8 goes on where it was
        wait_for_text(driver, STATUS, "Step 1:")
        (second,) = record_dir.glob("toy-seed8-*.jsonl")
        assert [x["step"] for x in recorded(second)] == [0, 1]
        click(driver, "stop")
        assert re.fullmatch(rf"Stopped\. Episode over: return [0-9.]+, success (True|False), 2 steps\. Saved in "
                            rf"{re.escape(str(second))}\. Press Start for another\.",
                            wait_for_text(driver, STATUS, "Stopped"))
        assert not recorded(second)[-1]["done"]  # stopped early: the report counts it as not finished
        assert "Traceback" not in driver.page_source
    assert requests == []  # no sentence made the browser fetch anything


def test_the_page_refuses_to_start_without_a_usable_folder_and_stops_when_a_write_fails(runs, tmp_path, monkeypatch):
    record_dir = tmp_path / "recordings"
    record_dir.write_text("a file where the folder should be")
    real_write = teaching_session.EpisodeRecorder.write

    def write_once(self, line):  # the disk fills after the first line
        if self.lines:
            raise OSError(28, "No space left on device")
        real_write(self, line)

    monkeypatch.setattr(teaching_session.EpisodeRecorder, "write", write_once)
    with served_page(page_args(runs.parents[2], record_dir)) as url, headless_chromium() as driver:
        driver.get(url)
        wait_for_text(driver, STATUS, "Pick an agent")
        pick(driver, "agents", str(runs))
        click(driver, "start")
        assert wait_for_text(driver, STATUS, "Error") == (
            f"Error: The recording folder {record_dir} cannot hold recordings (it is a file, not a folder), so no "
            "episode was started. Make it a folder you can write to, or start the page with --record-dir naming one.")
        assert text(driver, "#choice") == ""  # nothing started
        record_dir.unlink()
        click(driver, "start")
        wait_for_text(driver, STATUS, "Teaching agent")
        fill(driver, "sentence", "Sentence 0.")
        click(driver, "step")
        wait_for_text(driver, STATUS, "Step 0:")
        fill(driver, "sentence", "Sentence 1.")
        click(driver, "step")
        (path,) = record_dir.glob("*.jsonl")
        assert wait_for_text(driver, STATUS, "Error") == (
            f"Error: could not write step 1 to the recording {path} (No space left on device); the episode was "
            "stopped with its 1 earlier step(s) saved there: make room or choose another recording folder, then "
            "start a new episode")
        assert [x["sentence"] for x in recorded(path)] == ["Sentence 0."]
        click(driver, "step")  # the agent acts no more
        assert wait_for_text(driver, STATUS, "is over") == "The episode is over; press Start for a new one."
