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

The rule teachers and ``make_teacher`` are here; the simulated-human teacher is in
``ltdt_jax.simulated_human``, the LLM teacher in ``ltdt_jax.llm_teacher``, and what they all
share (the ``Teacher`` protocol, one random stream per environment) in ``ltdt_jax.teacher_base``.
"""
from __future__ import annotations

import inspect
import os

from envs.base import EnvSpec, Feedback
from envs.pools import SETTINGS, Pool, load_pool, realise
from ltdt_jax.llm_teacher import LLMTeacher
from ltdt_jax.simulated_human import SimulatedHumanTeacher
from ltdt_jax.teacher_base import EVAL_SPLIT, SILENCE, BatchTeacher, Teacher

TEACHERS = ("none", "aligned", "frequency", "simulated-human", "llm", "empty", "disturbed")


class SilentTeacher(BatchTeacher):
    """Always ("", ""): ``none`` (the no-language agent's aligned evaluation) and ``empty``
    (the corrupted-language ablation); two names for the two experiments that use it."""

    def speak(self, i, info, last_action):
        return SILENCE


class AlignedTeacher(BatchTeacher):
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


class FrequencyTeacher(BatchTeacher):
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


class DisturbedTeacher(BatchTeacher):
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
