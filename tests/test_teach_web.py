"""The teaching page in a real headless chromium: load the toy agent, teach two steps, watch the
recording grow, and see a bad checkpoint's error on the page. Skipped where the browser is missing."""
import json

import pytest

from experiments import teach
from experiments.screenshot_teach import (browser_missing, click, fill, free_port, headless_chromium, served_page,
                                          start_and_step, wait_for_text)

pytest.importorskip("gradio", reason="the page needs gradio (pip install -e '.[ui]')")
if browser_missing():
    pytest.skip(browser_missing(), allow_module_level=True)
from selenium.webdriver.common.by import By  # noqa: E402  (selenium exists: checked above)


def test_a_person_teaches_the_toy_agent_in_the_browser(toy_agent, tmp_path):
    record_dir = tmp_path / "recordings"
    args = teach.parse(["--web", "--env", "toy", "--seed", "7", "--record-dir", str(record_dir),
                        "--port", str(free_port())])
    with served_page(args) as url, headless_chromium() as driver:
        start_and_step(driver, url, str(toy_agent), [])
        assert "A" in wait_for_text(driver, "#world", "A")  # the toy grid, with the agent
        assert "Step 0" in wait_for_text(driver, "#choice", "Find the hidden goal square.")
        assert not list(record_dir.glob("*.jsonl"))  # the file appears with the first step

        click(driver, "hint")
        wait_for_text(driver, "#hint-text", "The expert's next action:")

        sentences = ["Move down toward the goal.", ""]
        for t, sentence in enumerate(sentences):
            fill(driver, "sentence", sentence)
            assert driver.find_element(By.CSS_SELECTOR, "#sentence textarea, #sentence input").get_attribute("value") == sentence
            click(driver, "step")
            choice = wait_for_text(driver, "#choice", f"Step {t + 1}")
            assert "The agent did:" in choice and "probability" in choice
            assert driver.find_element(By.ID, "hint-text").text == ""  # a step clears the old hint
            (path,) = record_dir.glob("toy-seed7-*.jsonl")
            lines = [json.loads(x) for x in path.read_text().splitlines()]
            assert len(lines) == t + 1  # one valid JSON line per step, written before the page answered
            assert (lines[-1]["step"], lines[-1]["sentence"], lines[-1]["seed"]) == (t, sentence, 7)
            assert lines[-1]["action_text"] in choice
            if lines[-1]["done"]:
                break
        box = driver.find_element(By.CSS_SELECTOR, "#sentence textarea, #sentence input")
        assert box.get_attribute("value") == ""  # emptied for the next step's sentence

        fill(driver, "checkpoint", str(tmp_path / "no-such-agent"))
        click(driver, "start")
        status = wait_for_text(driver, "#status", "Error")
        assert "no-such-agent is not a directory" in status and "Traceback" not in driver.page_source
        click(driver, "step")  # the failed load left no session behind
        assert "load an agent first" in wait_for_text(driver, "#status", "load an agent first")
