"""Screenshot the teaching page with headless chromium (pip install -e '.[test,ui]';
apt-get install chromium chromium-driver).

    python -m experiments.screenshot_teach --env toy --checkpoint DIR --out docs/teach-toy.png

Serves the page on 127.0.0.1 (a free port), loads the agent, feeds ``--sentences`` one step
each, and saves a PNG of the whole page. ``headless_chromium`` is the browser the page's test drives.
"""
from __future__ import annotations

import argparse
import contextlib
import shutil
import socket
import tempfile
import time
from pathlib import Path

from experiments import teach
from experiments.error_exit import UsageError, main_guard
from experiments.teach_web import build_page

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync")


def browser_missing() -> str | None:
    """Why the page cannot be driven here (None when selenium, chromium and chromedriver exist)."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[test]')"
    if not (shutil.which("chromium") or shutil.which("chromium-browser")):
        return "no chromium on PATH (apt-get install chromium chromium-driver)"
    if not shutil.which("chromedriver"):
        return "no chromedriver on PATH (apt-get install chromium-driver)"
    return None


@contextlib.contextmanager
def headless_chromium(width: int = 1200, height: int = 1200):
    """A selenium driver of a fresh headless chromium profile; quit on exit."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium") or shutil.which("chromium-browser")
    with tempfile.TemporaryDirectory(prefix="ltdt-chromium-") as profile:
        for flag in (*CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}"):
            options.add_argument(flag)
        driver = webdriver.Chrome(options=options, service=Service(shutil.which("chromedriver")))
        try:
            yield driver
        finally:
            driver.quit()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def served_page(args):
    """The page of ``args`` (parsed by ``experiments.teach.parse``) served in this process: its URL."""
    page = build_page(args)
    page.launch(server_name="127.0.0.1", server_port=args.port, prevent_thread_lock=True, quiet=True)
    try:
        yield f"http://127.0.0.1:{args.port}/"
    finally:
        page.close()


def wait_for_text(driver, css: str, text: str, timeout: float = 300.0) -> str:
    """The text of the element at ``css`` once it contains ``text``; a TimeoutError says what it held."""
    from selenium.common.exceptions import WebDriverException
    from selenium.webdriver.common.by import By

    deadline, seen = time.monotonic() + timeout, ""
    while time.monotonic() < deadline:
        try:
            seen = driver.find_element(By.CSS_SELECTOR, css).text
        except WebDriverException:
            seen = ""
        if text in seen:
            return seen
        time.sleep(0.2)
    raise TimeoutError(f"{css} did not show {text!r} within {timeout:g} s; it shows {seen!r}")


def fill(driver, elem_id: str, text: str) -> None:
    """Type ``text`` into the gradio textbox ``elem_id`` (replacing what it holds). Text that
    chromedriver cannot type (control characters, line separators, emoji beyond the Basic
    Multilingual Plane) is set through the input event a paste sends."""
    from selenium.webdriver.common.by import By

    box = driver.find_element(By.CSS_SELECTOR, f"#{elem_id} textarea, #{elem_id} input")
    box.clear()
    if text.isprintable() and all(ord(c) <= 0xFFFF for c in text):
        box.send_keys(text)
    else:
        driver.execute_script("arguments[0].value = arguments[1];"
                              "arguments[0].dispatchEvent(new Event('input', {bubbles: true}));", box, text)


def pick(driver, elem_id: str, option: str, timeout: float = 30.0) -> None:
    """Choose ``option`` in the gradio dropdown ``elem_id``, as a person does: open it, click the option."""
    from selenium.common.exceptions import WebDriverException
    from selenium.webdriver.common.by import By

    deadline = time.monotonic() + timeout
    while True:
        try:  # the list is filled when the page has loaded; until then a spinner covers it
            driver.find_element(By.CSS_SELECTOR, f"#{elem_id} input").click()
            driver.find_element(By.CSS_SELECTOR, f'#{elem_id} li[role=option][aria-label="{option}"]').click()
            return
        except WebDriverException:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def click(driver, elem_id: str) -> None:
    from selenium.webdriver.common.by import By

    driver.find_element(By.ID, elem_id).click()


def fit_window_to_page(driver, width: int = 1200) -> None:
    """Make the window as tall as the page, so that a screenshot holds all of it."""
    for _ in range(5):  # the page reflows at each new size
        height = driver.execute_script("return document.documentElement.scrollHeight")
        if driver.execute_script("return window.innerHeight") >= height:
            return
        driver.set_window_size(width, height + 140)  # the window's frame around the page
        time.sleep(0.3)


def start_and_step(driver, url: str, checkpoint: str, sentences) -> None:
    """Load the page, start an episode of ``checkpoint`` and feed ``sentences`` one step each."""
    driver.get(url)
    wait_for_text(driver, "#status", "Pick an agent")
    fill(driver, "checkpoint", checkpoint)  # typed: the screenshot's agent need not be under runs/
    click(driver, "start")
    wait_for_text(driver, "#status", "Teaching agent")
    for t, sentence in enumerate(sentences, start=1):
        fill(driver, "sentence", sentence)
        click(driver, "step")
        wait_for_text(driver, "#choice", f"Step {t}")


def run(argv=None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--seed", type=int, default=teach.EVAL_SEED_OFFSET)
    p.add_argument("--sentences", nargs="*", default=["Head for the goal.", "Good, keep going."],
                   help="one sentence per step before the screenshot")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="the folder whose agents the page lists")
    p.add_argument("--out", type=Path, required=True, help="the PNG to write")
    ours = p.parse_args(argv)
    missing = browser_missing()
    if missing:
        raise UsageError(f"cannot take a screenshot: {missing}")
    with tempfile.TemporaryDirectory(prefix="ltdt-screenshot-rec-") as record_dir:
        args = teach.parse(["--web", "--env", ours.env, "--checkpoint", str(ours.checkpoint), "--seed",
                            str(ours.seed), "--record-dir", record_dir, "--runs", str(ours.runs),
                            "--port", str(free_port())])
        with served_page(args) as url, headless_chromium() as driver:
            start_and_step(driver, url, str(ours.checkpoint), ours.sentences)
            time.sleep(0.5)  # let the picture finish drawing
            fit_window_to_page(driver)
            ours.out.parent.mkdir(parents=True, exist_ok=True)
            driver.save_screenshot(str(ours.out))
    print(f"wrote {ours.out} ({ours.out.stat().st_size // 1024} KiB)")
    return ours.out


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
