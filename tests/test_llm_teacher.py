"""The LLM teacher against hostile servers on 127.0.0.1 (issue 36): a server that drips a byte at a
time, one that never answers, one that stops mid-run, one that fails 3% of the requests and is then
fixed; replies of 50,000 characters, in Chinese, deeply nested, with control characters; a damaged
reply cache. Each gives the undisturbed result or fails in one line naming the input and the fix.
Deadlines are set small here; every wait of the fake servers is bounded."""
from __future__ import annotations

import http.server
import json
import threading
import time

import numpy as np
import pytest

from envs.registry import get_spec
from ltdt_jax.errors import TeacherError
from ltdt_jax.llm import ReplyCache, ReplyRefused, SentenceRules, nesting_depth, parse_reply
from ltdt_jax.llm_teacher import pool_sentences
from ltdt_jax.teachers import make_teacher
from test_reliability import FAST, copy_run, finished_run  # noqa: F401  (a fixture)
from test_teachers import Rollout, pool, spec, varied_infos  # noqa: F401  (fixtures)

GOOD = '{"speak": true, "sentence": "Careful, go up now."}'
CONTENT = {
    "long": '{"speak": true, "sentence": "' + "go up " * 8_333 + '"}',  # 50,000 characters
    "wordy": '{"speak": true, "sentence": "' + "go up and then " * 60 + 'stop."}',  # under the 4,000 cap
    "chinese": '{"speak": true, "sentence": "向上走，然后向左转，旗子就在那里。"}',
    "nested": '{"speak": true, "sentence": "x", "more": ' + "[" * 1_000 + "]" * 1_000 + "}",  # 2,000 characters
    "escape": '{"speak": true, "sentence": "\\u001b[31mGo up\\u001b[0m now."}',
    "digits": '{"speak": true, "sentence": "1 2 3 4"}',
    "notext": None,
}


def completion(content) -> bytes:
    return json.dumps({"choices": [{"message": {"role": "assistant", "content": content}}]}).encode()


class HostileHandler(http.server.BaseHTTPRequestHandler):
    """Answers /<mode>/v1/chat/completions the way the mode says; no wait lasts over 10 s."""

    protocol_version = "HTTP/1.1"

    def log_message(self, *args):
        pass

    def do_POST(self):
        body = self.rfile.read(int(self.headers["Content-Length"]))
        mode = self.path.strip("/").split("/")[0]
        server = self.server
        with server.lock:
            server.counts[mode] = count = server.counts.get(mode, 0) + 1
            seen = server.prompts.setdefault(mode, {})  # this mode's distinct requests, numbered from 1
            prompt = seen.setdefault(body, len(seen) + 1)
            # one request of a failing prompt fails: its first try and the teacher's 2 retries (rq1's
            # default); the same prompt asked again at a later step is answered
            failing = mode == "flaky" and prompt in server.fail_prompts and server.failed.get(prompt, 0) < 3
            if failing:
                server.failed[prompt] = server.failed.get(prompt, 0) + 1
        if mode == "silent" or (mode == "stops" and count > server.stop_after):
            server.release.wait(10.0)  # accepts, reads, never answers
            return
        if failing:
            self.send_error(500, "boom")  # never the start-up check (prompt 1)
            return
        if mode == "deep":  # the answer itself nests 50,000 levels
            payload = b'{"choices": ' + b"[" * 50_000 + b"]" * 50_000 + b"}"
        elif mode == "huge":  # 2 MiB of answer
            payload = completion(" " * (2 << 20) + GOOD)
        else:
            payload = completion(CONTENT.get(mode, GOOD))
        head = (f"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {len(payload)}\r\n\r\n"
                .encode())
        try:
            if mode == "drip":  # a byte every 50 ms: about 8 s for the whole answer
                for byte in head + payload:
                    self.wfile.write(bytes([byte]))
                    time.sleep(0.05)
            else:
                self.wfile.write(head + payload)
        except OSError:
            pass  # the client gave up


@pytest.fixture(scope="module")
def hostile():
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), HostileHandler)
    httpd.daemon_threads = True
    httpd.lock, httpd.counts, httpd.prompts, httpd.release = threading.Lock(), {}, {}, threading.Event()
    httpd.stop_after, httpd.fail_prompts, httpd.failed = 0, set(), {}
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    yield httpd
    httpd.release.set()
    httpd.shutdown()
    httpd.server_close()


def url_of(server, mode) -> str:
    return f"http://127.0.0.1:{server.server_address[1]}/{mode}/v1"


def teacher_for(spec, server, mode, tmp_path, **options):
    options = {"request_deadline": 0.5, "retries": 1, "cache_path": tmp_path / "replies.sqlite", **options}
    return make_teacher("llm", spec, base_url=url_of(server, mode), model="m", **options)


# -- deadlines ----------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["drip", "silent"])
def test_a_dripping_or_silent_server_stops_at_the_request_deadline_naming_the_url_and_the_flag(
        spec, hostile, tmp_path, mode):
    teacher = teacher_for(spec, hostile, mode, tmp_path)
    teacher.reset(2, 0)
    with pytest.raises(TeacherError) as err:  # the drip would finish after 8 s: a read timeout never fires
        teacher(varied_infos(2, 0), None, np.ones(2, bool))
    message = str(err.value)
    assert f"{url_of(hostile, mode)}/chat/completions" in message and "first request" in message
    assert "request deadline of 0.5 s" in message and "--llm-request-deadline" in message
    assert teacher.client.check() is not None  # the start-up check fails the same way


def test_a_server_that_stops_mid_evaluation_stops_it_at_the_deadline(spec, hostile, tmp_path):
    hostile.stop_after = hostile.counts.get("stops", 0) + 8
    teacher = teacher_for(spec, hostile, "stops", tmp_path, max_workers=4)
    teacher.reset(4, 0)
    teacher(varied_infos(4, 0), None, np.ones(4, bool))
    teacher(varied_infos(4, 1), None, np.ones(4, bool))
    assert teacher.stats["failures"] == 0
    with pytest.raises(TeacherError) as err:
        for step in range(2, 12):  # bounded: the failures stop it in the first step past the 8 answers
            teacher(varied_infos(4, step), None, np.ones(4, bool))
    message = str(err.value)
    assert "more than 5%" in message and url_of(hostile, "stops") in message
    assert "request deadline of 0.5 s" in message and "--llm-request-deadline" in message
    assert teacher.stats["calls"] == 12


def test_an_evaluation_past_its_deadline_stops_naming_the_flag(spec, hostile, tmp_path):
    teacher = teacher_for(spec, hostile, "drip", tmp_path, request_deadline=30.0, evaluation_deadline=0.4)
    teacher.reset(1, 0)
    with pytest.raises(TeacherError) as err:
        teacher(varied_infos(1, 0), None, np.ones(1, bool))
    message = str(err.value)
    assert "deadline of 0.4 s" in message and "--llm-eval-deadline" in message and url_of(hostile, "drip") in message


# -- replies that are not a sentence for the environment ------------------------------------------


@pytest.mark.parametrize("mode, reason", [
    ("long", "characters long, more than 4,000"), ("wordy", "more than a sentence here"),
    ("chinese", "letters are ASCII"),
    ("nested", "brackets"), ("deep", "nests deeper"), ("escape", "control or format characters"),
    ("digits", "no letters"), ("notext", "not text"), ("huge", "longer than 1048576 bytes"),
])
def test_replies_that_are_not_a_sentence_count_as_failed_requests(spec, hostile, tmp_path, mode, reason):
    teacher = teacher_for(spec, hostile, mode, tmp_path, max_failure_rate=1.0)
    teacher.reset(2, 0)
    assert teacher(varied_infos(2, 0), None, np.ones(2, bool)) == [("", "")] * 2
    assert teacher.stats["failures"] == 2 and teacher.stats["calls"] == 2
    assert reason in teacher.errors[-1]
    # Refused replies are not cached: the next teacher asks again.
    again = teacher_for(spec, hostile, mode, tmp_path, max_failure_rate=1.0)
    again.reset(2, 0)
    again(varied_infos(2, 0), None, np.ones(2, bool))
    assert again.stats["calls"] == 2 and again.stats["cache_hits"] == 0


def test_a_refused_reply_stops_the_run_at_the_first_request(spec, hostile, tmp_path):
    teacher = teacher_for(spec, hostile, "chinese", tmp_path)
    teacher.reset(1, 0)
    with pytest.raises(TeacherError, match="first request .* refused: .* letters are ASCII"):
        teacher(varied_infos(1, 0), None, np.ones(1, bool))


def test_sentence_rules_measure_the_pool(pool):
    rules = SentenceRules.from_sentences(pool_sentences(pool))
    longest = max(len(s.split()) for s in pool_sentences(pool))
    assert rules.max_words == max(3 * longest, 25) and rules.min_ascii_share == pytest.approx(0.8)
    assert rules.refusal("Careful, go up now.") is None
    assert rules.refusal("Go up to the café, Zoë.") is None  # accents in a Latin sentence pass
    assert "letters are ASCII" in rules.refusal("Иди вверх.")
    chinese = SentenceRules.from_sentences(["向上走。", "向左转。"])
    assert chinese.refusal("向右走。") is None and chinese.min_ascii_share == 0.0


def test_bounded_parsing_never_recurses():
    deep = "[" * 100_000 + "]" * 100_000
    assert nesting_depth(deep) == 100_000 and nesting_depth('{"a": "[[[[", "b": [1]}') == 2
    with pytest.raises(ReplyRefused, match="brackets"):
        parse_reply('{"speak": true, "sentence": "x"} ' + deep[:1000])
    with pytest.raises(ReplyRefused, match="characters long"):
        parse_reply(deep)


# -- the reply cache ------------------------------------------------------------------------------


def test_a_damaged_reply_cache_fails_in_one_line_naming_the_file_and_the_fix(spec, hostile, tmp_path):
    cache = tmp_path / "replies.sqlite"
    cache.write_bytes(b"this is not an SQLite database, " * 200)
    teacher = teacher_for(spec, hostile, "good", tmp_path)
    for use in (teacher.cache.check, lambda: (teacher.reset(1, 0), teacher(varied_infos(1, 0), None, [True]))):
        with pytest.raises(TeacherError) as err:
            use()
        message = str(err.value)
        assert str(cache) in message and "delete it" in message and "--llm-cache" in message
        assert "\n" not in message


def test_a_reply_cache_row_that_does_not_read_is_asked_again(tmp_path):
    cache = ReplyCache(tmp_path / "replies.sqlite")
    cache.put("k", (True, "Go up."))
    assert cache.get("k") == (True, "Go up.")
    cache.conn.execute("UPDATE replies SET reply = ? WHERE key = 'k'", ("[" * 10_000,))
    assert cache.get("k") is None
    cache.put("k", (False, ""))
    assert cache.get("k") == (False, "")


# -- in a run -------------------------------------------------------------------------------------


def run_args(run_dir, url, *extra):
    return ["--env", "toy", "--run-dir", str(run_dir), "--settings", "none", *FAST, "--teacher", "llm",
            "--llm-base-url", url, "--llm-model", "m", *extra]


def last_error(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: "), err
    return last


@pytest.mark.parametrize("mode", ["silent", "drip"])
def test_the_start_up_check_sends_a_real_request(hostile, tmp_path, capsys, mode):
    from experiments import rq1

    run_dir = tmp_path / "never"
    with pytest.raises(SystemExit) as exit_info:
        rq1.main(run_args(run_dir, url_of(hostile, mode), "--llm-request-deadline", "0.5"))
    assert exit_info.value.code == 2
    last = last_error(capsys)
    assert url_of(hostile, mode) in last and "--llm-base-url" in last and "--llm-request-deadline" in last
    assert not run_dir.exists()


def test_a_damaged_reply_cache_is_refused_before_any_work(hostile, tmp_path, capsys):
    from experiments import rq1

    cache = tmp_path / "replies.sqlite"
    cache.write_bytes(b"\x00garbage" * 500)
    run_dir = tmp_path / "never"
    with pytest.raises(SystemExit) as exit_info:
        rq1.main(run_args(run_dir, url_of(hostile, "good"), "--llm-cache", str(cache)))
    assert exit_info.value.code == 1
    last = last_error(capsys)
    assert str(cache) in last and "delete it" in last and "--llm-cache" in last
    assert not run_dir.exists()


@pytest.mark.parametrize("flag, value", [("--llm-eval-deadline", "0"), ("--llm-request-deadline", "inf"),
                                         ("--llm-request-deadline", "nan")])
def test_deadline_flags_must_be_positive_and_finite(hostile, tmp_path, capsys, flag, value):
    from experiments import rq1

    with pytest.raises(SystemExit) as exit_info:
        rq1.main(run_args(tmp_path / "never", url_of(hostile, "good"), flag, value))
    assert exit_info.value.code == 2 and flag in last_error(capsys)


def evaluations(run_dir):
    return sorted((run_dir / "eval").glob("*--llm-*.json"))


@pytest.mark.slow  # end to end: trains and runs a command (CI's slow step)
def test_an_evaluation_with_failed_requests_is_not_kept_and_a_rerun_asks_again(finished_run, hostile, tmp_path):
    from experiments import rq1

    run_dir = copy_run(finished_run, tmp_path)
    argv = run_args(run_dir, url_of(hostile, "flaky"), "--llm-cache", str(tmp_path / "replies.sqlite"))
    # one request fails (of about 50, how many depends on the agent's moves), below the 5% that stops
    # a run; failing every later ask of the same prompt too made 4 of 63 fail on one CI run
    hostile.fail_prompts = {30}
    rq1.run(argv)
    failed = json.loads((run_dir / "results.json").read_text())["rows"][0]["teacher_failed_requests"]
    assert 0 < failed <= 0.05
    assert not evaluations(run_dir)  # tolerated in the results, not kept as finished

    hostile.fail_prompts = set()  # the server is fixed: the rerun asks again (the failed prompts at least)
    before = hostile.counts["flaky"]
    rq1.run(argv)
    assert hostile.counts["flaky"] - before > 1  # more than the start-up check
    assert json.loads((run_dir / "results.json").read_text())["rows"][0]["teacher_failed_requests"] == 0.0
    assert len(evaluations(run_dir)) == 1

    before = hostile.counts["flaky"]
    rq1.run(argv)  # finished now: only the start-up check reaches the server
    assert hostile.counts["flaky"] - before == 1


@pytest.mark.slow  # end to end: trains and runs a command (CI's slow step)
def test_a_server_that_stops_mid_run_stops_the_run_in_one_line(finished_run, hostile, tmp_path, capsys):
    from experiments import rq1

    run_dir = copy_run(finished_run, tmp_path)
    hostile.stop_after = hostile.counts.get("stops", 0) + 10  # the start-up check and 9 evaluation requests
    with pytest.raises(SystemExit) as exit_info:
        rq1.main(run_args(run_dir, url_of(hostile, "stops"), "--llm-request-deadline", "0.5",
                          "--llm-cache", str(tmp_path / "replies.sqlite")))
    assert exit_info.value.code == 1
    last = last_error(capsys)
    assert url_of(hostile, "stops") in last and "request deadline of 0.5 s" in last and "--llm-request-deadline" in last
    assert not evaluations(run_dir)
