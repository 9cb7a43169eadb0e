"""The simulated-human teacher (NumPy, no JAX): an offline, seeded stand-in for the paper's
online GPT-4 teacher, which decides whether to speak, which parts to say, and merges or shortens
them the way a person does. Made by ``ltdt_jax.teachers.make_teacher("simulated-human", spec)``.
"""
from __future__ import annotations

import re
from typing import Any, Sequence

import numpy as np

from envs.base import EnvSpec, Feedback
from envs.pools import Pool
from ltdt_jax.teacher_base import SILENCE, BatchTeacher, last_was_mistake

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


class SimulatedHumanTeacher(BatchTeacher):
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
        mistake = last_was_mistake(last_action, self.previous_expert[i])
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
