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
import inspect
import json
import os
import re
import time
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from envs.base import EnvSpec, Feedback
from envs.pools import SETTINGS, Pool, load_pool, realise
from ltdt_jax.embedding_cache import default_cache_dir
from ltdt_jax.errors import TeacherError
from ltdt_jax.llm import Answer, ChatClient, ReplyCache, ReplyRefused, SentenceRules, parse_reply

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
# The LLM teacher: prompts and the failure rules here; the HTTP client, the reply rules and the
# reply cache in ltdt_jax/llm.py.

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


@dataclasses.dataclass
class _Request:
    env: int
    key: str
    body: dict


def pool_sentences(pool: Pool) -> list[str]:
    """Every template and paraphrase of a pool (slots unfilled): what the reply rules measure."""
    return [s for t in pool.templates.values() for s in (t.template, *t.paraphrases)]


class LLMTeacher(_BatchTeacher):
    """The paper's online teacher: a chat model given the task, the action space, the agent's
    last action, the template hindsight and foresight and a state summary, which decides whether
    to speak and what to say, as JSON ``{"speak": bool, "sentence": str}``.

    Works with any OpenAI-compatible ``/chat/completions`` endpoint (a hosted API or a local
    server; ``ltdt_jax.llm.ChatClient``). Each distinct prompt goes to the server once: replies
    are cached on disk keyed by (server, model, prompt, sampling settings). A failed request
    (after ``retries``, or when its deadline passed), an unparsable reply and a reply that is not
    a sentence for this environment (``ltdt_jax.llm.SentenceRules``, measured on ``pool``) count
    as silence and are counted in ``stats``; but a teacher that fails silently is no teacher, so
    a failure of the first request, failures of more than ``max_failure_rate`` of the requests,
    or an evaluation that passes its deadline raise ``TeacherError`` naming the URL and the error.

    Deviation from the official code: the hints given to the model are the hand-written
    templates (the paper), not pool paraphrases (the official code).

    Args:
      base_url, model, api_key_env, retries: the server (see ``ltdt_jax.llm.ChatClient``; the
        paper's model: GPT-4).
      request_deadline: seconds one request may take in all (connection, reads, retries).
      evaluation_deadline: seconds from this teacher's first request to the last: one teacher
        serves one evaluation.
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
        request_deadline: float = 60.0,
        evaluation_deadline: float = 10_800.0,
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
        self.client = ChatClient(base_url, model, api_key_env, request_deadline, retries)
        self.url, self.model = self.client.url, model
        if not 0 < float(evaluation_deadline) < float("inf") or int(max_workers) < 1 or int(history) < 0:
            raise ValueError("llm teacher: evaluation_deadline must be a finite number of seconds > 0, history >= 0, "
                             "max_workers >= 1")
        self.evaluation_deadline = float(evaluation_deadline)
        self.evaluation_end: float | None = None  # time.monotonic() at the deadline, from the first request
        self.temperature = float(temperature)
        self.max_tokens = int(max_tokens)
        self.history = int(history)
        self.max_workers = int(max_workers)
        if not 0.0 <= float(max_failure_rate) <= 1.0 or int(min_requests) < 1:
            raise ValueError("llm teacher: max_failure_rate must lie in [0, 1] and min_requests be >= 1")
        self.max_failure_rate = float(max_failure_rate)
        self.min_requests = int(min_requests)
        self.rules = SentenceRules.from_sentences(pool_sentences(pool))
        self.cache = ReplyCache(default_cache_dir() / "llm_replies.sqlite" if cache_path is None else cache_path)
        self.previous_expert: list[Any] = []
        self.past_actions: list[list[str]] = []
        self.stats.update(calls=0, failures=0, cache_hits=0, silences=0, retries=0)
        self.errors: list[str] = []  # the last few failure messages, for the evaluation report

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

    def reply(self, answer: Answer) -> tuple[bool, str] | str:
        """(speak, sentence) from one request's answer, or why it failed: the server's error, a
        reply that is not the JSON asked for, or a sentence the rules refuse."""
        if answer.content is None:
            return answer.error
        try:
            reply = parse_reply(answer.content)
        except ReplyRefused as err:
            return str(err)
        refusal = self.rules.refusal(reply[1]) if reply[0] else None
        if refusal:
            return f"the model's sentence is refused: {refusal}: {reply[1][:200]!r}"
        return reply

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
            cached = self.cache.get(key)
            # A cached sentence the rules refuse (stored before they held) is asked for again.
            if cached is not None and not (cached[0] and self.rules.refusal(cached[1])):
                self.stats["cache_hits"] += 1
                out[i] = self._texts(cached)
            else:
                pending.append(_Request(int(i), key, body))
        if pending:
            if self.evaluation_end is None:
                self.evaluation_end = time.monotonic() + self.evaluation_deadline
            workers = min(self.max_workers, len(pending))
            with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as executor:
                answers = list(executor.map(lambda req: self.client.complete(req.body, self.evaluation_end), pending))
            replies = [self.reply(answer) for answer in answers]
            first = self.stats["calls"] == 0
            for req, answer, reply in zip(pending, answers, replies):
                self.stats["calls"] += 1
                self.stats["retries"] += answer.retries
                if isinstance(reply, str):
                    self.stats["failures"] += 1
                    self.errors = (self.errors + [reply])[-20:]
                    out[req.env] = SILENCE
                else:
                    self.cache.put(req.key, reply)
                    out[req.env] = self._texts(reply)
            if time.monotonic() >= self.evaluation_end:
                raise TeacherError(
                    f"the llm teacher's evaluation passed its deadline of {self.evaluation_deadline:g} s after "
                    f"{self.stats['calls']} requests to {self.url}: raise --llm-eval-deadline, or use a faster "
                    "server (replies received so far are cached)"
                )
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
    ``aligned``: ``setting=`` (one of ``envs.pools.SETTINGS``); ``frequency``: ``p=``;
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
