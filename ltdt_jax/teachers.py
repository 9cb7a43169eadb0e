"""Teachers: who speaks to the agent at evaluation time, and what they say (NumPy, no JAX).

The evaluator's feedback hook calls a teacher once per time step for a whole batch of
environments and embeds the returned texts in one batch::

    teacher = make_teacher("simulated-human", spec)          # pool: spec.pool_path, test split
    teacher.reset(num_envs=len(envs), seed=0)
    texts = teacher(infos, None, active)                      # right after reset
    ...
    texts = teacher(infos, actions, active)                   # after each env.step
    # texts[i] == (hindsight_text, foresight_text); a merged sentence sits in the first slot.

Teachers word feedback from the pool's **test** split, so an agent is always taught in
wordings it never saw in training. ``TEACHERS`` names them:

  none             silence, the no-language evaluation.
  aligned          the training realisation of one language setting (aligned-evaluation table).
  frequency        pool H+F with probability ``p`` at each step, else silence (frequency ablation).
  simulated-human  an offline stand-in for the paper's online GPT-4 teacher (the default).
  llm              an OpenAI-compatible chat model deciding whether and what to speak (the paper).
  empty            silence at every step (the corrupted-language ablation's "empty feedback").
  disturbed        pool wording of ``spec.disturb``-ed feedback at every step (the other ablation).
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import http.client
import inspect
import json
import os
import re
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from envs.base import EnvSpec, Feedback
from envs.language import SETTINGS, Pool, load_pool, realise
from ltdt_jax.embedding import default_cache_dir, open_sqlite
from ltdt_jax.errors import TeacherError

TEACHERS = ("none", "aligned", "frequency", "simulated-human", "llm", "empty", "disturbed")
SILENCE = ("", "")
EVAL_SPLIT = "test"


class Teacher(Protocol):
    """Feedback for a batch of environments, one call per time step.

    ``reset(num_envs, seed)`` starts a batch of episodes (seeded: the same seed gives the same
    words). ``__call__(infos, last_actions, active)`` takes each env's latest ``info`` (see
    ``envs.base``), the actions just taken (``None`` right after reset) and a mask of envs still
    running, and returns one (hindsight_text, foresight_text) pair per env: ("", "") for silence
    and for finished envs, a merged sentence in the first slot. The teachers here also keep a
    ``stats`` dict of counts for the evaluation report.
    """

    def reset(self, num_envs: int, seed: int, slots: Sequence[int] | None = None) -> None: ...

    def __call__(
        self, infos: Sequence[Mapping], last_actions: Sequence | None, active: np.ndarray
    ) -> list[tuple[str, str]]: ...


def _check_batch(infos: Sequence[Mapping], last_actions: Sequence | None, active, num_envs: int):
    """Validate one call's arguments against the batch started by ``reset``; returns the mask."""
    if num_envs < 0:
        raise RuntimeError("call teacher.reset(num_envs, seed) before the first step")
    if len(infos) != num_envs:
        raise ValueError(
            f"got {len(infos)} infos but reset() started {num_envs} envs; pass one info per env"
        )
    if last_actions is not None and len(last_actions) != num_envs:
        raise ValueError(
            f"got {len(last_actions)} last_actions for {num_envs} envs; pass one per env (or None)"
        )
    active = np.asarray(active, dtype=bool).reshape(-1)
    if active.shape != (num_envs,):
        raise ValueError(f"active has shape {active.shape}, expected ({num_envs},): one flag per env")
    return active


class _BatchTeacher:
    """Shared plumbing: one random stream per env (env i's draws do not depend on the others)."""

    def __init__(self, spec: EnvSpec, pool: Pool):
        self.spec = spec
        self.pool = pool
        self.num_envs = -1
        self.rngs: list[np.random.Generator] = []
        self.stats: dict[str, int] = {"steps": 0, "spoke": 0}

    def reset(self, num_envs: int, seed: int, slots: Sequence[int] | None = None) -> None:
        """A new batch of ``num_envs`` episodes. Env i draws from the random stream of slot
        ``slots[i]`` (default i), the slot-th child of ``SeedSequence(seed)``, so an evaluation
        run in chunks of slots speaks as one run over all of them."""
        if int(num_envs) < 0:
            raise ValueError(f"num_envs must be >= 0, got {num_envs}")
        self.num_envs = int(num_envs)
        slots = range(self.num_envs) if slots is None else list(slots)
        if len(slots) != self.num_envs:
            raise ValueError(f"got {len(slots)} slots for {self.num_envs} envs; pass one per env")
        # SeedSequence(seed).spawn(n)[k] is SeedSequence(seed, spawn_key=(k,)).
        self.rngs = [np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(k),))) for k in slots]

    def __call__(self, infos, last_actions, active) -> list[tuple[str, str]]:
        active = _check_batch(infos, last_actions, active, self.num_envs)
        out = []
        for i in range(self.num_envs):
            if not active[i]:
                out.append(SILENCE)
                continue
            last = None if last_actions is None else last_actions[i]
            texts = self.speak(i, infos[i], last)
            self.stats["steps"] += 1
            self.stats["spoke"] += texts != SILENCE
            out.append(texts)
        return out

    def speak(self, i: int, info: Mapping, last_action: Any) -> tuple[str, str]:
        raise NotImplementedError

    def word(self, feedback: Feedback | None, rng: np.random.Generator) -> str:
        return "" if feedback is None else self.pool.sample_text(feedback, rng, EVAL_SPLIT)


class SilentTeacher(_BatchTeacher):
    """Always ("", ""): ``none`` (the no-language agent's aligned evaluation) and ``empty``
    (the corrupted-language ablation); two names for the two experiments that use it."""

    def speak(self, i, info, last_action):
        return SILENCE


class AlignedTeacher(_BatchTeacher):
    """The same realisation as a training language setting, worded from the test split."""

    def __init__(self, spec: EnvSpec, pool: Pool, setting: str):
        super().__init__(spec, pool)
        if setting not in SETTINGS:
            raise ValueError(f"aligned teacher: setting={setting!r} is not known; use one of {SETTINGS}")
        self.setting = setting

    def speak(self, i, info, last_action):
        return realise(
            self.pool, info.get("hindsight"), info.get("foresight"), self.setting, self.rngs[i], EVAL_SPLIT
        )


class FrequencyTeacher(_BatchTeacher):
    """Pool H+F with probability ``p`` at each step, otherwise silence (the paper's frequency
    ablation, e.g. p = 0.2 or 0.4)."""

    def __init__(self, spec: EnvSpec, pool: Pool, p: float):
        super().__init__(spec, pool)
        if not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"frequency teacher: p={p!r} must be a probability in [0, 1]")
        self.p = float(p)

    def speak(self, i, info, last_action):
        rng = self.rngs[i]
        if rng.random() >= self.p:
            return SILENCE
        return realise(self.pool, info.get("hindsight"), info.get("foresight"), "pool_hf", rng, EVAL_SPLIT)


class DisturbedTeacher(_BatchTeacher):
    """At every step, both parts go through ``spec.disturb`` (wrong action / object / direction,
    praise and criticism flipped) and are then worded from the pool's test split. ``mode`` picks
    one of ``spec.disturb_modes`` where the environment has several rules (None: its default)."""

    def __init__(self, spec: EnvSpec, pool: Pool, mode: str | None = None):
        super().__init__(spec, pool)
        if mode is not None and mode not in spec.disturb_modes:
            known = (f"one of {', '.join(spec.disturb_modes)}" if spec.disturb_modes
                     else "none (it has one rule): leave the mode out")
            raise ValueError(f"{spec.name} has no such disturbance rule (no disturbance mode {mode!r}); "
                             f"its modes: {known}")
        self.extra = {} if mode is None else {"mode": mode}

    def speak(self, i, info, last_action):
        rng = self.rngs[i]
        parts = []
        for feedback in (info.get("hindsight"), info.get("foresight")):
            if feedback is not None:
                feedback = self.spec.disturb(feedback, rng, **self.extra)
                if not isinstance(feedback, Feedback):
                    raise TypeError(
                        f"{self.spec.name}: disturb() returned {type(feedback).__name__}; it must "
                        "return an envs.base.Feedback whose key is in the pool"
                    )
            parts.append(self.word(feedback, rng))
        return parts[0], parts[1]


def _last_was_mistake(last_action: Any, previous_expert: Any) -> bool | None:
    """Whether the agent's last action differs from the expert's at the previous state; None when
    either is unknown (the start of an episode, or an env that gave no expert action)."""
    if last_action is None or previous_expert is None:
        return None
    # Flattened: the evaluator's action rows are [A] arrays, a single-head env's expert action an
    # int (comparing shapes (1,) and () called every step a mistake, so the teacher never kept quiet).
    return not np.array_equal(np.asarray(last_action).reshape(-1), np.asarray(previous_expert).reshape(-1))


_SENTENCE_END = re.compile(r"(?<=[.!?])\s+")
# Ways one person joins a comment on the last move with advice for the next, in one sentence.
_MERGES = ("{h}, so {f}", "{h}; {f}", "{h} - {f}", "{h}, and now {f}", "{h}. Next, {f}")


def _lower_first(text: str) -> str:
    """Lower-case the first letter when the sentence continues another ("Move" -> "move"), but
    leave "I", acronyms and names in capitals alone."""
    first = text.split(" ", 1)[0]
    if len(first) > 1 and first[0].isupper() and first[1:].islower() and first not in ("I'm", "I'll", "I'd"):
        return text[0].lower() + text[1:]
    return text


def shorten(text: str, feedback: Feedback) -> str:
    """Keep only the sentences of ``text`` that carry its slot values (or, for a slot-free
    comment, its shortest sentence): a terse teacher says the content and drops the rest."""
    sentences = [s for s in _SENTENCE_END.split(text.strip()) if s]
    if len(sentences) <= 1:
        return text
    values = [str(v).lower() for v in feedback.slots.values() if str(v)]
    if values:
        keep = [s for s in sentences if any(v in s.lower() for v in values)]
        return " ".join(keep) if keep else text
    return min(sentences, key=len)


def merge(hindsight: str, foresight: str, rng: np.random.Generator) -> str:
    """One sentence from the two parts, the way a person runs them together."""
    pattern = _MERGES[int(rng.integers(len(_MERGES)))]
    h = hindsight.strip().rstrip(".!?;,")
    f = foresight.strip()
    return pattern.format(h=h, f=_lower_first(f))


class SimulatedHumanTeacher(_BatchTeacher):
    """An offline, seeded stand-in for the paper's online GPT-4 teacher.

    The paper lets GPT-4 decide at each step *whether* to speak, *what* to say (hindsight,
    foresight or both) and *how* (rephrasing, combining, shortening). Its appendix shows the
    three behaviours: merging H and F into one sentence, dropping the hindsight and giving only
    foresight, and staying silent when the agent does not need help; the official prompts tell
    the model to be reluctant to speak while the agent is on track. This teacher reproduces that
    with explicit rates:

    Whether to speak, from whether the agent's last action equalled the expert's action at the
    previous state (``np.array_equal``):
      * ``p_speak_at_start = 1.0``: right after reset there is no last action; a teacher opens
        with guidance (the official evaluators always give the first foresight).
      * ``p_speak_on_track = 0.3``: reluctant while the agent follows the expert; 0.3 lies between
        the 0.2 and 0.4 rates the paper probes in its frequency ablation.
      * ``p_speak_after_mistake = 1.0``: always after a mistake, when the correction matters most.
    What to say, as probabilities of (hindsight only, foresight only, both):
      * ``parts_on_track = (0.2, 0.6, 0.2)``: mostly the next step, sometimes praise.
      * ``parts_after_mistake = (0.3, 0.2, 0.5)``: mostly the correction with the next step.
      (A missing part, e.g. no hindsight after reset, falls back to the other.)
    How to say it, each part worded from the pool's test split:
      * ``p_merge = 0.3``: when both parts are said, run them into one sentence (first slot).
      * ``p_shorten = 0.2``: per part, keep only the sentences that carry the content.
    ``stats`` counts steps and utterances, split by on-track / after-mistake / start.
    """

    def __init__(
        self,
        spec: EnvSpec,
        pool: Pool,
        p_speak_on_track: float = 0.3,
        p_speak_after_mistake: float = 1.0,
        p_speak_at_start: float = 1.0,
        parts_on_track: Sequence[float] = (0.2, 0.6, 0.2),
        parts_after_mistake: Sequence[float] = (0.3, 0.2, 0.5),
        p_merge: float = 0.3,
        p_shorten: float = 0.2,
    ):
        super().__init__(spec, pool)
        for name, p in [
            ("p_speak_on_track", p_speak_on_track),
            ("p_speak_after_mistake", p_speak_after_mistake),
            ("p_speak_at_start", p_speak_at_start),
            ("p_merge", p_merge),
            ("p_shorten", p_shorten),
        ]:
            if not 0.0 <= float(p) <= 1.0:
                raise ValueError(f"simulated-human teacher: {name}={p!r} must be a probability in [0, 1]")
        self.p_speak = {
            "start": float(p_speak_at_start),
            "on_track": float(p_speak_on_track),
            "mistake": float(p_speak_after_mistake),
        }
        self.parts = {}
        for name, probs in [("on_track", parts_on_track), ("mistake", parts_after_mistake)]:
            probs = np.asarray(probs, dtype=float)
            if probs.shape != (3,) or probs.min() < 0 or abs(probs.sum() - 1.0) > 1e-6:
                raise ValueError(
                    f"simulated-human teacher: parts_{'after_mistake' if name == 'mistake' else name}"
                    f"={tuple(probs)} must be three probabilities (hindsight only, foresight only, "
                    "both) that sum to 1"
                )
            self.parts[name] = probs
        self.p_merge = float(p_merge)
        self.p_shorten = float(p_shorten)
        self.previous_expert: list[Any] = []
        for case in self.p_speak:
            self.stats[f"{case}_steps"] = 0
            self.stats[f"{case}_spoke"] = 0

    def reset(self, num_envs: int, seed: int, slots: Sequence[int] | None = None) -> None:
        super().reset(num_envs, seed, slots)
        self.previous_expert = [None] * self.num_envs

    def speak(self, i, info, last_action):
        rng = self.rngs[i]
        mistake = _last_was_mistake(last_action, self.previous_expert[i])
        self.previous_expert[i] = info.get("expert_action")
        # An unknown comparison mid-episode (an env without expert actions) counts as on track.
        case = "start" if last_action is None else ("mistake" if mistake else "on_track")
        self.stats[f"{case}_steps"] += 1
        if rng.random() >= self.p_speak[case]:
            return SILENCE
        hindsight, foresight = info.get("hindsight"), info.get("foresight")
        choice = int(rng.choice(3, p=self.parts["on_track" if case == "start" else case]))
        say_h = choice in (0, 2) or foresight is None
        say_f = choice in (1, 2) or hindsight is None
        h = self._say(hindsight, rng) if say_h else ""
        f = self._say(foresight, rng) if say_f else ""
        if h and f and rng.random() < self.p_merge:
            h, f = merge(h, f, rng), ""
        if (h, f) != SILENCE:
            self.stats[f"{case}_spoke"] += 1
        return h, f

    def _say(self, feedback: Feedback | None, rng: np.random.Generator) -> str:
        if feedback is None:
            return ""
        text = self.word(feedback, rng)
        return shorten(text, feedback) if rng.random() < self.p_shorten else text


# --------------------------------------------------------------------------------------------
# The LLM teacher: an OpenAI-compatible chat-completions client on the standard library.

_SYSTEM_PROMPT = (
    "You coach a learning agent while it acts, the way a patient human teacher would. You see "
    "the true state of the game and hints from a simulator that knows the best action. Answer "
    "with one JSON object and nothing else."
)

_USER_PROMPT = """Task: {task}
Actions the agent can take: {actions}
The agent's last action: {last_action}{verdict}{history}
State: {summary}
Hint about the last action (hindsight): {hindsight}
Hint about the next action (foresight): {foresight}

Decide whether to say something to the agent now. Speak after a mistake; while the agent is on \
track you may stay quiet. If you speak, talk like a person: rephrase, combine or shorten the \
hints, or use only one of them, in at most 25 words.
Reply with JSON only: {{"speak": true or false, "sentence": "what you say, or an empty string"}}"""


def _first_json_object(text: str, key: str) -> dict | None:
    """The first ``{...}`` in a reply that parses as a JSON object holding ``key`` (models wrap
    JSON in prose or code fences)."""
    decoder = json.JSONDecoder()
    for match in re.finditer(r"\{", text):
        try:
            value, _ = decoder.raw_decode(text, match.start())
        except json.JSONDecodeError:
            continue
        if isinstance(value, dict) and key in value:
            return value
    return None


def parse_reply(content: str) -> tuple[bool, str] | None:
    """(speak, sentence) from a model's reply text; None if it is not the JSON we asked for."""
    obj = _first_json_object(content, "speak")
    if obj is None:
        return None
    speak, sentence = obj["speak"], obj.get("sentence", "")
    if isinstance(speak, str) and speak.strip().lower() in ("true", "false"):
        speak = speak.strip().lower() == "true"
    if not isinstance(speak, bool) or not isinstance(sentence, str):
        return None
    sentence = " ".join(sentence.split())
    return (speak and bool(sentence)), (sentence if speak else "")


@dataclasses.dataclass
class _Request:
    env: int
    key: str
    body: dict


class LLMTeacher(_BatchTeacher):
    """The paper's online teacher: a chat model given the task, the action space, the agent's
    last action, the template hindsight and foresight and a state summary, which decides whether
    to speak and what to say, as JSON ``{"speak": bool, "sentence": str}``.

    Works with any OpenAI-compatible ``/chat/completions`` endpoint (a hosted API or a local
    server). Each distinct prompt goes to the server once: replies are cached on disk keyed by
    (model, prompt, sampling settings). A failed request (after ``retries``), a timeout or an
    unparsable reply counts as silence and is counted in ``stats``; but a teacher that fails
    silently is no teacher, so a failure of the first request, or failures of more than
    ``max_failure_rate`` of the requests, raise ``TeacherError`` naming the URL and the error.

    Deviation from the official code: the hints given to the model are the hand-written
    templates (the paper), not pool paraphrases (the official code).

    Args:
      base_url: the API root, e.g. ``https://api.openai.com/v1`` or ``http://127.0.0.1:8000/v1``.
      model: the model name sent to the server (the paper: GPT-4).
      api_key_env: the environment variable holding the API key; unset means no
        ``Authorization`` header (fine for local servers).
      timeout: seconds allowed for each socket operation of one request.
      retries: extra attempts after a timeout, a connection error, HTTP 429 or 5xx.
      cache_path: the SQLite reply cache; default ``default_cache_dir() / "llm_replies.sqlite"``.
      temperature, max_tokens: sampling settings (the official code: 0.7, 100).
      history: how many earlier actions of the episode to list in the prompt.
      max_workers: concurrent requests for one step's batch of environments.
      max_failure_rate: the share of failed requests that stops the evaluation (checked on at
        least ``min_requests`` requests while it runs, on every request with ``check_failures(
        final=True)``); a failure of the very first request always stops it, unless this is 1.
    """

    def __init__(
        self,
        spec: EnvSpec,
        pool: Pool,
        base_url: str = "https://api.openai.com/v1",
        model: str = "gpt-4",
        api_key_env: str = "OPENAI_API_KEY",
        timeout: float = 30.0,
        retries: int = 2,
        cache_path: str | os.PathLike | None = None,
        temperature: float = 0.7,
        max_tokens: int = 100,
        history: int = 0,
        max_workers: int = 8,
        max_failure_rate: float = 0.05,
        min_requests: int = 20,
    ):
        super().__init__(spec, pool)
        parsed = urllib.parse.urlparse(base_url)
        if parsed.scheme not in ("http", "https") or not parsed.netloc:
            raise ValueError(
                f"llm teacher: base_url={base_url!r} must be an http(s) URL such as "
                "http://127.0.0.1:8000/v1"
            )
        self.url = base_url.rstrip("/") + "/chat/completions"
        self.model = model
        self.api_key_env = api_key_env
        self.api_key = os.environ.get(api_key_env, "") if api_key_env else ""
        if not self.api_key and parsed.netloc.endswith("openai.com"):
            raise ValueError(
                f"llm teacher: {base_url} needs an API key; put it in the environment variable "
                f"{api_key_env} (or choose another with api_key_env=)"
            )
        if float(timeout) <= 0 or int(retries) < 0 or int(max_workers) < 1 or int(history) < 0:
            raise ValueError(
                "llm teacher: timeout must be > 0, retries >= 0, history >= 0, max_workers >= 1"
            )
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.temperature = float(temperature)
        self.max_tokens = int(max_tokens)
        self.history = int(history)
        self.max_workers = int(max_workers)
        if not 0.0 <= float(max_failure_rate) <= 1.0 or int(min_requests) < 1:
            raise ValueError("llm teacher: max_failure_rate must lie in [0, 1] and min_requests be >= 1")
        self.max_failure_rate = float(max_failure_rate)
        self.min_requests = int(min_requests)
        if cache_path is None:
            cache_path = default_cache_dir() / "llm_replies.sqlite"
        self.cache_path = Path(cache_path)
        self._conn = None
        self._conn_pid = -1
        self.previous_expert: list[Any] = []
        self.past_actions: list[list[str]] = []
        self.stats.update(calls=0, failures=0, cache_hits=0, silences=0, retries=0)
        self.errors: list[str] = []  # the last few failure messages, for the evaluation report

    # -- the disk cache -----------------------------------------------------------------------

    @property
    def conn(self):
        if self._conn is None or self._conn_pid != os.getpid():
            self._conn = open_sqlite(self.cache_path)
            self._conn.execute(
                "CREATE TABLE IF NOT EXISTS replies (key TEXT PRIMARY KEY, reply TEXT NOT NULL)"
            )
            self._conn_pid = os.getpid()
        return self._conn

    def _cached(self, key: str) -> tuple[bool, str] | None:
        row = self.conn.execute("SELECT reply FROM replies WHERE key = ?", (key,)).fetchone()
        if row is None:
            return None
        speak, sentence = json.loads(row[0])
        return bool(speak), str(sentence)

    def _store(self, key: str, reply: tuple[bool, str]) -> None:
        row = (key, json.dumps(list(reply)))
        self.conn.execute("INSERT OR IGNORE INTO replies VALUES (?, ?)", row)

    # -- prompts and requests -----------------------------------------------------------------

    def reset(self, num_envs: int, seed: int, slots: Sequence[int] | None = None) -> None:
        super().reset(num_envs, seed, slots)
        self.previous_expert = [None] * self.num_envs
        self.past_actions = [[] for _ in range(self.num_envs)]

    def prompt(self, i: int, info: Mapping, last_action: Any) -> str:
        """The user message for env ``i`` at this step."""
        if last_action is None:
            last, verdict = "none yet (the episode has just started)", ""
        else:
            last = str(info.get("last_action_text", last_action))
            mistake = _last_was_mistake(last_action, self.previous_expert[i])
            verdict = "" if mistake is None else (
                " (not what an expert would have done)" if mistake else " (what an expert would have done)"
            )
        earlier = self.past_actions[i][-self.history :] if self.history else []
        history = f"\nEarlier actions, oldest first: {', '.join(earlier)}" if earlier else ""

        def hint(feedback: Feedback | None) -> str:
            return "none" if feedback is None else self.pool.template_text(feedback)

        return _USER_PROMPT.format(
            task=info.get("task", "") or "(not given)",
            actions=self.spec.action_description or "(not described)",
            last_action=last,
            verdict=verdict,
            history=history,
            summary=info.get("summary", "") or "(no summary)",
            hindsight=hint(info.get("hindsight")),
            foresight=hint(info.get("foresight")),
        )

    def _post(self, body: dict) -> tuple[bool, str] | str:
        """One request with retries: the parsed reply, or an error message."""
        data = json.dumps(body).encode("utf-8")
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        error = ""
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats["retries"] += 1
                time.sleep(min(0.25 * 2 ** (attempt - 1), 4.0))
            request = urllib.request.Request(self.url, data=data, headers=headers, method="POST")
            try:
                with urllib.request.urlopen(request, timeout=self.timeout) as response:
                    payload = response.read().decode("utf-8", errors="replace")
            except urllib.error.HTTPError as err:
                error = f"HTTP {err.code} from {self.url}"
                if err.code == 429 or err.code >= 500:
                    continue
                return error  # 4xx: the request itself is wrong; retrying will not help
            except (OSError, http.client.HTTPException) as err:  # URLError, timeouts, resets
                reason = getattr(err, "reason", err)
                error = f"no reply from {self.url} ({type(reason).__name__}: {reason})"
                continue
            try:
                content = json.loads(payload)["choices"][0]["message"]["content"]
            except (json.JSONDecodeError, KeyError, IndexError, TypeError):
                return f"the server's answer is not a chat completion: {payload[:200]!r}"
            reply = parse_reply(content if isinstance(content, str) else "")
            if reply is None:
                return f"the model's reply is not the JSON asked for: {str(content)[:200]!r}"
            return reply
        return error

    def __call__(self, infos, last_actions, active) -> list[tuple[str, str]]:
        active = _check_batch(infos, last_actions, active, self.num_envs)
        out: list[tuple[str, str]] = [SILENCE] * self.num_envs
        pending: list[_Request] = []
        for i in np.flatnonzero(active):
            last = None if last_actions is None else last_actions[i]
            messages = [
                {"role": "system", "content": _SYSTEM_PROMPT},
                {"role": "user", "content": self.prompt(i, infos[i], last)},
            ]
            body = {
                "model": self.model,
                "messages": messages,
                "temperature": self.temperature,
                "max_tokens": self.max_tokens,
            }
            # Keyed by server and request, so a local test server never answers for a hosted model.
            key = hashlib.sha256(json.dumps([self.url, body], sort_keys=True).encode("utf-8")).hexdigest()
            self.previous_expert[i] = infos[i].get("expert_action")
            if last is not None:
                self.past_actions[i].append(str(infos[i].get("last_action_text", last)))
            cached = self._cached(key)
            if cached is not None:
                self.stats["cache_hits"] += 1
                out[i] = self._texts(cached)
            else:
                pending.append(_Request(int(i), key, body))
        if pending:
            workers = min(self.max_workers, len(pending))
            with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as executor:
                replies = list(executor.map(lambda req: self._post(req.body), pending))
            first = self.stats["calls"] == 0
            for req, reply in zip(pending, replies):
                self.stats["calls"] += 1
                if isinstance(reply, str):
                    self.stats["failures"] += 1
                    self.errors = (self.errors + [reply])[-20:]
                    out[req.env] = SILENCE
                else:
                    self._store(req.key, reply)
                    out[req.env] = self._texts(reply)
            if first and isinstance(replies[0], str) and self.max_failure_rate < 1.0:
                raise TeacherError(
                    f"the first request of the llm teacher failed ({replies[0]}) in {self.url}: start the "
                    f"server or fix --llm-base-url / --llm-model (model {self.model!r})"
                )
            self.check_failures()
        for i in np.flatnonzero(active):
            self.stats["steps"] += 1
            spoke = out[i] != SILENCE
            self.stats["spoke"] += spoke
            self.stats["silences"] += not spoke
        return out

    def check_failures(self, final: bool = False) -> None:
        """Raise ``TeacherError`` when more than ``max_failure_rate`` of the requests failed: of
        at least ``min_requests`` while the evaluation runs, of all of them when ``final``."""
        calls, failures = self.stats["calls"], self.stats["failures"]
        if not failures or self.max_failure_rate >= 1.0:
            return
        if failures > self.max_failure_rate * (calls if final else max(calls, self.min_requests)):
            raise TeacherError(
                f"{failures} of {calls} requests of the llm teacher failed, more than {self.max_failure_rate:.0%} "
                f"(last: {self.errors[-1]}), in {self.url}: check that the server answers chat completions "
                f"for model {self.model!r} there, then rerun (failed evaluations are not kept)"
            )

    @staticmethod
    def _texts(reply: tuple[bool, str]) -> tuple[str, str]:
        speak, sentence = reply
        return (sentence, "") if speak and sentence else SILENCE


def make_teacher(
    name: str, spec: EnvSpec, pool: Pool | str | os.PathLike | None = None, **options
) -> Teacher:
    """The teacher called ``name`` (one of ``TEACHERS``) for environment ``spec``.

    ``pool`` is the paraphrase pool to word feedback from (its test split); None loads
    ``spec.pool_path``, and a path loads a user's own pool file instead. Options:
    ``aligned``: ``setting=`` (one of ``envs.language.SETTINGS``); ``frequency``: ``p=``;
    ``simulated-human`` and ``llm``: see their classes.
    """
    if name not in TEACHERS:
        raise ValueError(f"unknown teacher {name!r}; choose one of {', '.join(TEACHERS)}")
    if pool is None:
        pool = load_pool(spec.pool_path)
    elif not isinstance(pool, Pool):
        pool = load_pool(pool)
    makers = {
        "none": SilentTeacher,
        "empty": SilentTeacher,
        "aligned": AlignedTeacher,
        "frequency": FrequencyTeacher,
        "simulated-human": SimulatedHumanTeacher,
        "llm": LLMTeacher,
        "disturbed": DisturbedTeacher,
    }
    required = {
        "aligned": ("setting", f"one of {SETTINGS}"),
        "frequency": ("p", "the probability of feedback at each step, e.g. 0.2"),
    }
    if name in required and required[name][0] not in options:
        option, what = required[name]
        raise TypeError(f"the {name} teacher needs {option}= ({what})")
    maker = makers[name]
    parameters = inspect.signature(maker.__init__).parameters
    accepted = [p for p in parameters if p not in ("self", "spec", "pool")]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise TypeError(
            f"the {name} teacher does not take option(s) {unknown}; it takes {accepted or 'no options'}"
        )
    return maker(spec, pool, **options)
