"""The LLM teacher (NumPy, no JAX): the paper's online teacher, a chat model asked at each step
whether and what to say. Its prompts and failure rules are here; the HTTP client, the reply
rules and the reply cache in ``ltdt_jax.llm``. Made by ``ltdt_jax.teachers.make_teacher("llm", spec)``.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import json
import os
import time
from typing import Any, Mapping, Sequence

import numpy as np

from envs.base import EnvSpec, Feedback
from envs.pools import Pool
from ltdt_jax.embedding_cache import default_cache_dir
from ltdt_jax.errors import TeacherError
from ltdt_jax.llm import Answer, ChatClient, ReplyCache, ReplyRefused, SentenceRules, parse_reply
from ltdt_jax.teacher_base import SILENCE, BatchTeacher, check_batch, last_was_mistake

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


class LLMTeacher(BatchTeacher):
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
            mistake = last_was_mistake(last_action, self.previous_expert[i])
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
        active = check_batch(infos, last_actions, active, self.num_envs)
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

