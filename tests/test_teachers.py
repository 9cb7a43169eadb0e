"""Teachers: silence, aligned realisation, measured speak rates, disturbance, and the LLM client
against a small HTTP server on 127.0.0.1."""
from __future__ import annotations

import http.server
import json
import threading
import time

import numpy as np
import pytest

from envs.base import EnvSpec, Feedback
from envs.pools import SETTINGS, load_pool, realise
from envs.registry import get_spec
from ltdt_jax.errors import TeacherError
from ltdt_jax.llm import ReplyRefused, parse_reply
from ltdt_jax.simulated_human import merge, shorten
from ltdt_jax.teachers import TEACHERS, make_teacher

DIRECTIONS = ("up", "down", "left", "right")

# A pool of our own for these tests: 20 paraphrases per template (16 train, 2 validation, 2 test).
_OPENERS = ("", "Okay, ", "Right, ", "Listen: ", "Hey, ")
_BODIES = {
    "on_track": ("you are doing fine.", "that was a good move.", "nice, keep it up.", "well played so far."),
    "wrong_move": (
        "going {action} was a mistake.",
        "{action} was the wrong call.",
        "you should not have gone {action}. Think again.",
        "that {action} step cost you.",
    ),
    "go": ("head {direction} next.", "now step {direction}.", "your next move is {direction}.", "try {direction} now."),
}
_KINDS = {"on_track": "hindsight", "wrong_move": "hindsight", "go": "foresight"}
_TEMPLATES = {"on_track": "You are doing well.", "wrong_move": "Moving {action} was wrong.", "go": "Move {direction}."}


def write_pool(path):
    templates = {}
    for key, bodies in _BODIES.items():
        sentences = [f"{o}{b}" if o else b[0].upper() + b[1:] for b in bodies for o in _OPENERS]
        templates[key] = {"kind": _KINDS[key], "template": _TEMPLATES[key], "paraphrases": sentences}
    path.write_text(json.dumps({"env": "dummy", "format_version": 1, "templates": templates}))
    return path


def disturb(feedback: Feedback, rng: np.random.Generator) -> Feedback:
    """Flip praise and criticism; point the foresight the wrong way."""
    if feedback.key == "on_track":
        return Feedback("wrong_move", {"action": str(rng.choice(DIRECTIONS))})
    if feedback.key == "wrong_move":
        return Feedback("on_track")
    wrong = [d for d in DIRECTIONS if d != feedback.slots["direction"]]
    return Feedback("go", {"direction": str(rng.choice(wrong))})


@pytest.fixture
def spec(tmp_path):
    return EnvSpec(
        name="dummy",
        make_env=lambda **kw: None,
        make_behaviour=lambda **kw: None,
        pool_path=write_pool(tmp_path / "pool.json"),
        disturb=disturb,
        action_heads=(4,),
        state_shape=(2,),
        state_dtype="float32",
        max_episode_steps=50,
        return_scale=1.0,
        target_return=1.0,
        tasks={},
        action_description="0 up, 1 down, 2 left, 3 right",
    )


@pytest.fixture
def pool(spec):
    return load_pool(spec.pool_path)


def texts_of(pool, key, split, slots=None):
    return {s.format_map(slots or {}) for s in pool.templates[key].part(split)}


class Rollout:
    """Infos as an environment would give them: the agent follows the expert with probability
    ``p_correct``; hindsight compares its last action with the expert's at the previous state."""

    def __init__(self, num_envs, p_correct=0.7, seed=0):
        self.rng = np.random.default_rng(seed)
        self.n, self.p_correct = num_envs, p_correct
        self.expert = self.rng.integers(4, size=num_envs)

    def reset(self):
        return [self.info(i, None) for i in range(self.n)]

    def info(self, i, hindsight):
        return {
            "task": "reach the flag",
            "expert_action": int(self.expert[i]),
            "hindsight": hindsight,
            "foresight": Feedback("go", {"direction": DIRECTIONS[self.expert[i]]}),
            "summary": "the flag is 3 cells up",
            "success": False,
        }

    def step(self):
        """(actions, infos, mistakes) for one step of all envs."""
        mistakes = self.rng.random(self.n) >= self.p_correct
        actions = np.where(mistakes, (self.expert + self.rng.integers(1, 4, size=self.n)) % 4, self.expert)
        hindsights = [
            Feedback("wrong_move", {"action": DIRECTIONS[a]}) if m else Feedback("on_track")
            for a, m in zip(actions, mistakes)
        ]
        self.expert = self.rng.integers(4, size=self.n)
        return list(actions), [self.info(i, h) for i, h in enumerate(hindsights)], mistakes


def run(teacher, num_envs=8, steps=30, seed=0, p_correct=0.7):
    rollout = Rollout(num_envs, p_correct, seed=100 + seed)
    teacher.reset(num_envs, seed)
    active = np.ones(num_envs, bool)
    outputs = [teacher(rollout.reset(), None, active)]
    for _ in range(steps):
        actions, infos, mistakes = rollout.step()
        outputs.append(teacher(infos, actions, active))
    return outputs


def test_make_teacher_errors(spec, pool, tmp_path):
    with pytest.raises(ValueError, match="unknown teacher 'gpt'"):
        make_teacher("gpt", spec)
    with pytest.raises(TypeError, match=r"the aligned teacher needs setting="):
        make_teacher("aligned", spec)
    with pytest.raises(TypeError, match=r"the frequency teacher needs p="):
        make_teacher("frequency", spec)
    with pytest.raises(TypeError, match=r"does not take option\(s\) \['rate'\]"):
        make_teacher("simulated-human", spec, rate=0.3)
    with pytest.raises(ValueError, match="setting='gpt_hf' is not known"):
        make_teacher("aligned", spec, setting="gpt_hf")
    with pytest.raises(ValueError, match=r"p=1.5 must be a probability"):
        make_teacher("frequency", spec, p=1.5)
    with pytest.raises(ValueError, match="parts_on_track"):
        make_teacher("simulated-human", spec, parts_on_track=(0.5, 0.5, 0.5))
    teacher = make_teacher("none", spec, pool)
    with pytest.raises(RuntimeError, match="call teacher.reset"):
        teacher([{}], None, np.ones(1, bool))
    teacher.reset(2, 0)
    with pytest.raises(ValueError, match="got 1 infos but reset\\(\\) started 2 envs"):
        teacher([{}], None, np.ones(2, bool))
    # A user's own pool file replaces the shipped one.
    own = tmp_path / "own.json"
    own.write_text(spec.pool_path.read_text().replace("Move {direction}.", "Go {direction}."))
    aligned = make_teacher("aligned", spec, own, setting="template_f")
    aligned.reset(1, 0)
    assert aligned([Rollout(1).reset()[0]], None, np.ones(1, bool))[0][1].startswith("Go ")


@pytest.mark.parametrize("name", ["none", "empty"])
def test_silent_teachers(spec, name):
    for step in run(make_teacher(name, spec)):
        assert step == [("", "")] * 8


def test_every_teacher_is_reproducible_and_silent_when_inactive(spec, tmp_path):
    options = {"aligned": {"setting": "pool_hf"}, "frequency": {"p": 0.5}, "llm": None}
    for name in TEACHERS:
        if options.get(name, {}) is None:
            continue  # the llm teacher has its own tests below
        make = lambda: make_teacher(name, spec, **options.get(name, {}))
        assert run(make(), seed=3) == run(make(), seed=3), name
        teacher = make()
        teacher.reset(3, 0)
        infos = Rollout(3).reset()
        out = teacher(infos, None, np.array([True, False, True]))
        assert out[1] == ("", ""), name
    assert run(make_teacher("simulated-human", spec), seed=3) != run(make_teacher("simulated-human", spec), seed=4)


def test_env_streams_do_not_depend_on_the_batch(spec):
    """Env i's feedback is the same whether it runs alone or beside others."""
    teacher = make_teacher("simulated-human", spec)
    infos = Rollout(4, seed=5).reset()
    teacher.reset(4, seed=9)
    together = teacher(infos, None, np.ones(4, bool))
    teacher.reset(4, seed=9)
    only_two = teacher(infos, None, np.array([False, False, True, False]))
    assert only_two[2] == together[2]


@pytest.mark.parametrize("setting", SETTINGS)
def test_aligned_matches_training_realisation_on_test_wordings(spec, pool, setting):
    teacher = make_teacher("aligned", spec, setting=setting)
    rollout = Rollout(6, seed=1)
    teacher.reset(6, 0)
    teacher(rollout.reset(), None, np.ones(6, bool))
    for _ in range(20):
        actions, infos, _ = rollout.step()
        out = teacher(infos, actions, np.ones(6, bool))
        for (h, f), info in zip(out, infos):
            hind, fore = info["hindsight"], info["foresight"]
            if setting.startswith("template"):
                assert (h, f) == realise(pool, hind, fore, setting, np.random.default_rng(0))
            else:
                parts = "" if setting == "none" else setting.split("_")[1]
                expect_h, expect_f = "h" in parts, "f" in parts
                assert (h in texts_of(pool, hind.key, "test", hind.slots)) if expect_h else h == ""
                assert (f in texts_of(pool, "go", "test", fore.slots)) if expect_f else f == ""


@pytest.mark.parametrize("p", [0.0, 0.3, 1.0])
def test_frequency_speak_rate(spec, pool, p):
    outputs = run(make_teacher("frequency", spec, p=p), num_envs=50, steps=399)  # 20,000 env-steps
    spoken = [pair for step in outputs for pair in step if pair != ("", "")]
    rate = len(spoken) / 20_000
    assert abs(rate - p) < 0.015  # binomial std at p=0.3 is 0.0032
    test_f = {s.format(direction=d) for s in pool.templates["go"].part("test") for d in DIRECTIONS}
    assert all(f in test_f for _, f in spoken)  # H+F from the test split


def test_simulated_human_rates(spec, pool):
    teacher = make_teacher("simulated-human", spec, p_speak_on_track=0.25, p_speak_after_mistake=0.9)
    rollout = Rollout(40, p_correct=0.6, seed=2)
    teacher.reset(40, 0)
    first = teacher(rollout.reset(), None, np.ones(40, bool))
    assert all(pair != ("", "") for pair in first)  # p_speak_at_start = 1 by default
    spoke = {True: [], False: []}
    for _ in range(400):
        actions, infos, mistakes = rollout.step()
        for pair, mistake in zip(teacher(infos, actions, np.ones(40, bool)), mistakes):
            spoke[bool(mistake)].append(pair != ("", ""))
    assert abs(np.mean(spoke[False]) - 0.25) < 0.02 and len(spoke[False]) > 8000
    assert abs(np.mean(spoke[True]) - 0.9) < 0.02 and len(spoke[True]) > 5000
    stats = teacher.stats
    assert stats["mistake_steps"] == len(spoke[True]) and stats["on_track_steps"] == len(spoke[False])
    assert stats["mistake_spoke"] == sum(spoke[True]) and stats["start_steps"] == 40


def test_simulated_human_defaults_always_correct_mistakes(spec):
    teacher = make_teacher("simulated-human", spec)
    run(teacher, num_envs=20, steps=100, p_correct=0.5)
    assert teacher.stats["mistake_spoke"] == teacher.stats["mistake_steps"] > 500
    assert 0.25 < teacher.stats["on_track_spoke"] / teacher.stats["on_track_steps"] < 0.35


def test_simulated_human_words_from_the_test_split(spec, pool):
    teacher = make_teacher("simulated-human", spec, p_speak_on_track=1.0, p_merge=0.5, p_shorten=0.5)
    test_h = set().union(*(texts_of(pool, "wrong_move", "test", {"action": d}) for d in DIRECTIONS))
    test_h |= texts_of(pool, "on_track", "test")
    test_f = set().union(*(texts_of(pool, "go", "test", {"direction": d}) for d in DIRECTIONS))
    train = set().union(
        *(texts_of(pool, "wrong_move", "train", {"action": d}) for d in DIRECTIONS),
        *(texts_of(pool, "go", "train", {"direction": d}) for d in DIRECTIONS),
        texts_of(pool, "on_track", "train"),
    )
    shortened = {shorten(t, Feedback("wrong_move", {"action": d})) for t in test_h for d in DIRECTIONS}
    kinds = {"h": 0, "f": 0, "hf": 0, "merged": 0}
    for step in run(teacher, num_envs=20, steps=100):
        for h, f in step:
            assert h not in train and f not in train
            if h and f:
                kinds["hf"] += 1
                assert h in test_h | shortened and f in test_f
            elif f:
                kinds["f"] += 1
                assert f in test_f
            elif h in test_h | shortened:
                kinds["h"] += 1
            elif h:
                kinds["merged"] += 1  # one sentence: a test hindsight run into a test foresight
                assert any(h.startswith(x.rstrip(".!?;,")) for x in test_h | shortened), h
                assert any(h.lower().endswith(x.lower()) for x in test_f), h
    assert min(kinds.values()) > 50, kinds


def test_merge_and_shorten():
    rng = np.random.default_rng(0)
    merged = {merge("Great job!", "Move left now.", rng) for _ in range(100)}
    assert "Great job, so move left now." in merged and "Great job. Next, move left now." in merged
    assert all("!" not in m and "left" in m for m in merged)
    assert merge("Good.", "I think up is best.", rng).endswith("I think up is best.")  # "I" stays
    fb = Feedback("wrong_move", {"action": "left"})
    assert shorten("You should not have gone left. Think again.", fb) == "You should not have gone left."
    assert shorten("Well done! You are on the right track.", Feedback("on_track")) == "Well done!"
    assert shorten("One sentence about left.", fb) == "One sentence about left."


def test_disturbed_teacher(spec, pool):
    teacher = make_teacher("disturbed", spec)
    rollout = Rollout(10, seed=4)
    teacher.reset(10, 0)
    for h, f in teacher(rollout.reset(), None, np.ones(10, bool)):
        assert h == "" and f  # no hindsight after reset; the foresight is still disturbed
    for _ in range(30):
        actions, infos, _ = rollout.step()
        for (h, f), info in zip(teacher(infos, actions, np.ones(10, bool)), infos):
            true_dir = info["foresight"].slots["direction"]
            wrong_f = set().union(*(texts_of(pool, "go", "test", {"direction": d}) for d in DIRECTIONS if d != true_dir))
            assert f in wrong_f  # at every step, the direction is wrong
            if info["hindsight"].key == "on_track":  # praise became criticism
                assert h in set().union(*(texts_of(pool, "wrong_move", "test", {"action": d}) for d in DIRECTIONS))
            else:
                assert h in texts_of(pool, "on_track", "test")


# -- the LLM teacher against a local server ---------------------------------------------------


class ChatHandler(http.server.BaseHTTPRequestHandler):
    """Answers /<mode>/v1/chat/completions the way the mode says."""

    def log_message(self, *args):  # keep the test output quiet
        pass

    def do_POST(self):
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        mode = self.path.strip("/").split("/")[0]
        server = self.server
        with server.lock:
            server.requests.append((mode, dict(self.headers), body))
            count = sum(1 for m, _, _ in server.requests if m == mode)
        content = {
            "good": 'Sure. {"speak": true, "sentence": "Careful, go up now."}',
            "fenced": '```json\n{"speak": "true", "sentence": "  Up   is right. "}\n```',
            "quiet": '{"speak": false, "sentence": ""}',
            "malformed": '{"speak": true, "sentence": "Go up',
            "prose": "You should go up.",
            "slow": '{"speak": true, "sentence": "late"}',
            "flaky": '{"speak": true, "sentence": "Second try worked."}',
        }.get(mode)
        if mode == "error" or (mode == "flaky" and count == 1):
            self.send_error(500, "boom")
            return
        if mode == "forbidden":
            self.send_error(401, "no key")
            return
        if mode == "slow":
            time.sleep(3.0)
        if mode == "notchat":
            payload = b"<html>not json</html>"
        else:
            payload = json.dumps({"choices": [{"message": {"role": "assistant", "content": content}}]}).encode()
        try:
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(payload)))
            self.end_headers()
            self.wfile.write(payload)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the client gave up (the slow mode)


@pytest.fixture(scope="module")
def server():
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), ChatHandler)
    httpd.daemon_threads = True
    httpd.requests, httpd.lock = [], threading.Lock()
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield httpd
    httpd.shutdown()
    httpd.server_close()


def llm(spec, server, mode, tmp_path, **options):
    url = f"http://127.0.0.1:{server.server_address[1]}/{mode}/v1"
    options = {"request_deadline": 10.0, "retries": 1, "cache_path": tmp_path / "replies.sqlite", **options}
    return make_teacher("llm", spec, base_url=url, model="test-model", **options)


def requests_for(server, mode):
    with server.lock:
        return [r for r in server.requests if r[0] == mode]


def test_llm_good_reply_prompt_and_cache(spec, server, tmp_path, monkeypatch):
    monkeypatch.setenv("TEST_LLM_KEY", "secret-123")
    teacher = llm(spec, server, "good", tmp_path, api_key_env="TEST_LLM_KEY", history=2)
    teacher.reset(2, 0)
    infos = [
        {"task": "reach the flag", "expert_action": 0, "hindsight": None,
         "foresight": Feedback("go", {"direction": "up"}), "summary": "flag 3 cells up"},
        {"task": "reach the flag", "expert_action": 2, "hindsight": None,
         "foresight": Feedback("go", {"direction": "left"})},
    ]
    assert teacher(infos, None, np.ones(2, bool)) == [("Careful, go up now.", "")] * 2
    sent = requests_for(server, "good")[:2]  # concurrent requests: in either order
    assert all(h["Authorization"] == "Bearer secret-123" and b["model"] == "test-model" for _, h, b in sent)
    prompt = next(b["messages"][-1]["content"] for _, _, b in sent if "Move up." in b["messages"][-1]["content"])
    for piece in ("reach the flag", "0 up, 1 down, 2 left, 3 right", "flag 3 cells up",
                  "none yet", '"speak"', '"sentence"'):
        assert piece in prompt, piece
    other = next(b["messages"][-1]["content"] for _, _, b in sent if "Move left." in b["messages"][-1]["content"])
    assert "State: (no summary)" in other

    infos2 = [dict(infos[0], hindsight=Feedback("wrong_move", {"action": "down"}), last_action_text="move down"),
              dict(infos[1], hindsight=Feedback("on_track"))]
    teacher(infos2, [1, 2], np.ones(2, bool))
    prompts = [r[2]["messages"][-1]["content"] for r in requests_for(server, "good")[2:4]]
    first = next(p for p in prompts if "move down" in p)
    assert "Moving down was wrong." in first and "not what an expert would have done" in first
    second = next(p for p in prompts if "move down" not in p)
    assert "last action: 2 (what an expert would have done)" in second and "You are doing well." in second

    # The same prompts again (a new teacher, same cache file): no request reaches the server.
    before = len(requests_for(server, "good"))
    again = llm(spec, server, "good", tmp_path, api_key_env="TEST_LLM_KEY", history=2)
    again.reset(2, 0)
    assert again(infos, None, np.ones(2, bool)) == [("Careful, go up now.", "")] * 2
    assert len(requests_for(server, "good")) == before
    assert again.stats["cache_hits"] == 2 and again.stats["calls"] == 0
    assert teacher.stats["calls"] == 4 and teacher.stats["failures"] == 0 and teacher.stats["silences"] == 0


def test_llm_quiet_and_lenient_replies(spec, server, tmp_path):
    quiet = llm(spec, server, "quiet", tmp_path)
    quiet.reset(3, 0)
    assert quiet(Rollout(3).reset(), None, np.ones(3, bool)) == [("", "")] * 3
    assert quiet.stats["silences"] == 3 and quiet.stats["failures"] == 0
    fenced = llm(spec, server, "fenced", tmp_path)
    fenced.reset(1, 0)
    assert fenced(Rollout(1).reset(), None, np.ones(1, bool)) == [("Up is right.", "")]


@pytest.mark.parametrize("mode, attempts", [("malformed", 1), ("prose", 1), ("notchat", 1), ("error", 2), ("forbidden", 1)])
def test_llm_bad_replies_count_as_silence(spec, server, tmp_path, mode, attempts):
    teacher = llm(spec, server, mode, tmp_path, max_failure_rate=1.0)  # tolerate every failure
    teacher.reset(2, 0)
    before = len(requests_for(server, mode))
    assert teacher(Rollout(2).reset(), None, np.ones(2, bool)) == [("", "")] * 2
    stats = teacher.stats
    assert stats["calls"] == 2 and stats["failures"] == 2 and stats["silences"] == 2 and stats["cache_hits"] == 0
    assert len(requests_for(server, mode)) - before == 2 * attempts  # 5xx is retried, the rest not
    assert teacher.errors
    # Failures are not cached: the next step asks again.
    teacher(Rollout(2).reset(), None, np.ones(2, bool))
    assert teacher.stats["calls"] == 4


def test_llm_deadline_and_retry(spec, server, tmp_path):
    slow = llm(spec, server, "slow", tmp_path, request_deadline=0.2, retries=0, max_failure_rate=1.0)
    slow.reset(1, 0)
    assert slow(Rollout(1).reset(), None, np.ones(1, bool)) == [("", "")]  # gave up: the reply comes after 3 s
    assert slow.stats["failures"] == 1
    assert "within the request deadline of 0.2 s" in slow.errors[-1] and "--llm-request-deadline" in slow.errors[-1]
    flaky = llm(spec, server, "flaky", tmp_path, retries=2)
    flaky.reset(1, 0)
    assert flaky(Rollout(1).reset(), None, np.ones(1, bool)) == [("Second try worked.", "")]
    assert flaky.stats["retries"] == 1 and flaky.stats["failures"] == 0


def varied_infos(n, step):
    """Infos whose prompts differ at every step, so that no reply comes from the cache."""
    return [dict(info, summary=f"step {step} env {i}") for i, info in enumerate(Rollout(n).reset())]


@pytest.mark.parametrize("mode", ["error", "forbidden", "notchat"])
def test_llm_first_request_failing_stops_with_the_url_and_the_error(spec, server, tmp_path, mode):
    teacher = llm(spec, server, mode, tmp_path, retries=0)
    teacher.reset(2, 0)
    with pytest.raises(TeacherError) as err:
        teacher(varied_infos(2, 0), None, np.ones(2, bool))
    message = str(err.value)
    assert f"/{mode}/v1/chat/completions" in message and "first request" in message
    assert {"error": "HTTP 500", "forbidden": "HTTP 401", "notchat": "not a chat completion"}[mode] in message


def test_llm_unreachable_server_stops_at_once(spec, tmp_path):
    teacher = make_teacher("llm", spec, base_url="http://127.0.0.1:9/v1", model="m", retries=0,
                           cache_path=tmp_path / "r.sqlite")
    teacher.reset(1, 0)
    with pytest.raises(TeacherError, match=r"http://127.0.0.1:9/v1/chat/completions.*(refused|Connection)"):
        teacher(varied_infos(1, 0), None, np.ones(1, bool))


class CountingHandler(http.server.BaseHTTPRequestHandler):
    """Answers every request but fails the ones whose number is a multiple of ``server.every``."""

    def log_message(self, *args):
        pass

    def do_POST(self):
        self.rfile.read(int(self.headers["Content-Length"]))
        with self.server.lock:
            self.server.count += 1
            fail = self.server.count % self.server.every == 0
        if fail:
            self.send_error(500, "boom")
            return
        payload = json.dumps({"choices": [{"message": {"content": '{"speak": false, "sentence": ""}'}}]}).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(payload)))
        self.end_headers()
        self.wfile.write(payload)


@pytest.mark.parametrize("every, stops", [(5, True), (50, False)])
def test_llm_failure_rate_above_five_percent_stops(spec, tmp_path, every, stops):
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), CountingHandler)
    httpd.daemon_threads, httpd.lock, httpd.count, httpd.every = True, threading.Lock(), 0, every
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        teacher = make_teacher("llm", spec, base_url=f"http://127.0.0.1:{httpd.server_address[1]}/v1", model="m",
                               retries=0, max_workers=1, cache_path=tmp_path / "r.sqlite")
        teacher.reset(4, 0)
        def steps():
            for step in range(25):  # 100 requests
                teacher(varied_infos(4, step), None, np.ones(4, bool))
            teacher.check_failures(final=True)
        if stops:  # 20% fail: stopped as soon as the failures pass 5% of 20 requests
            with pytest.raises(TeacherError, match="more than 5%"):
                steps()
            assert teacher.stats["calls"] <= 12
        else:  # 2% fail: tolerated, and counted
            steps()
            assert teacher.stats["failures"] == 2 and teacher.stats["calls"] == 100
    finally:
        httpd.shutdown()
        httpd.server_close()


def test_llm_option_errors(spec, monkeypatch, tmp_path):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with pytest.raises(ValueError, match="needs an API key; put it in the environment variable OPENAI_API_KEY"):
        make_teacher("llm", spec, cache_path=tmp_path / "r.sqlite")
    with pytest.raises(ValueError, match="must be an http"):
        make_teacher("llm", spec, base_url="localhost:8000")


def test_parse_reply():
    assert parse_reply('{"speak": true, "sentence": "Go up."}') == (True, "Go up.")
    assert parse_reply('noise {"a": 1} then {"speak": true, "sentence": "x"}') == (True, "x")
    assert parse_reply('{"speak": false, "sentence": "ignored"}') == (False, "")
    assert parse_reply('{"speak": true, "sentence": ""}') == (False, "")
    for bad in ('{"speak": "maybe", "sentence": "x"}', '{"speak": true, "sentence": 3}', "no json at all"):
        with pytest.raises(ReplyRefused, match="not the JSON asked for"):
            parse_reply(bad)


def test_simulated_human_keeps_quiet_on_track_with_single_head_action_rows():
    """The evaluator passes [A] action rows; a single-head env's expert action is an int. The two
    must compare equal when they name the same action, or the teacher never stays silent."""
    from ltdt_jax.teacher_base import last_was_mistake

    assert last_was_mistake(np.array([2]), 2) is False
    assert last_was_mistake(np.array([2]), 3) is True
    assert last_was_mistake(np.array([1, 2]), np.array([1, 2])) is False
    spec = get_spec("toy")
    teacher = make_teacher("simulated-human", spec)
    teacher.reset(200, 0)
    env = spec.make_env()
    infos = []
    for b in range(200):
        _, info = env.reset(seed=b)
        infos.append(info)
    teacher(infos, None, np.ones(200, bool))
    follow = [np.array([i["expert_action"]]) for i in infos]
    stepped = [env_step(spec, b, i["expert_action"]) for b, i in enumerate(infos)]
    teacher(stepped, follow, np.ones(200, bool))
    on_track = teacher.stats["on_track_steps"]
    assert on_track == 200 and teacher.stats["mistake_steps"] == 0
    assert 0.15 < teacher.stats["on_track_spoke"] / on_track < 0.45  # p_speak_on_track = 0.3


def env_step(spec, seed, action):
    env = spec.make_env()
    env.reset(seed=seed)
    return env.step(action)[4]
