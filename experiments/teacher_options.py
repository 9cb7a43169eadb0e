"""A teacher's options: those a command's flags give, those that change what it says (the
evaluation key's part and the results columns), and the bookkeeping of its failed requests."""
from __future__ import annotations

from typing import Mapping


def resolve_teacher_options(args, name: str, options: Mapping | None) -> dict:
    """A teacher's options: the command's own (``options``), else those its flags give. Everything
    here but ``NOT_SAID`` changes what the teacher says, so it is in the cache key."""
    flags = {}
    if name == "llm":
        flags = dict(base_url=args.llm_base_url, model=args.llm_model, api_key_env=args.llm_api_key_env,
                     request_deadline=args.llm_request_deadline, evaluation_deadline=args.llm_eval_deadline,
                     **({"cache_path": args.llm_cache} if args.llm_cache is not None else {}))
    elif name == "aligned" and getattr(args, "teacher_setting", None) is not None:
        flags = {"setting": args.teacher_setting}
    elif name == "frequency" and getattr(args, "teacher_p", None) is not None:
        flags = {"p": args.teacher_p}
    elif name == "disturbed" and getattr(args, "disturb_mode", None) is not None:
        flags = {"mode": args.disturb_mode}
    return dict(flags, **(options or {}))


# Teacher options that do not change what it says: where the API key and the replies are kept, and
# the deadlines (an evaluation that passed one failed, and failed evaluations are not kept).
NOT_SAID = ("api_key_env", "cache_path", "request_deadline", "evaluation_deadline")


def teacher_key_options(options: Mapping) -> dict:
    """The options that change what a teacher says (the cache key's part): all but ``NOT_SAID``."""
    return {k: v for k, v in options.items() if k not in NOT_SAID}


# The results column of a teacher option, named as the flag that sets it; others are teacher_<option>.
OPTION_COLUMNS = {"base_url": "llm_base_url", "model": "llm_model", "setting": "teacher_setting", "p": "teacher_p",
                  "mode": "disturb_mode"}


def teacher_columns(evaluation: Mapping, spec) -> dict:
    """The options that changed what an evaluation's teacher said (``teacher_key_options``), as results columns:
    none for a teacher without options (the simulated human), so those tables are as they were; the
    disturbed teacher's rule where the environment has several, the default one included."""
    options = teacher_key_options(evaluation.get("teacher_options") or {})
    if evaluation.get("teacher") == "disturbed" and spec.disturb_modes:
        options.setdefault("mode", spec.disturb_modes[0])  # EnvSpec.disturb_modes: the default's first
    return {OPTION_COLUMNS.get(k, f"teacher_{k}"): v for k, v in options.items()}


def check_teacher_failures(teacher) -> None:
    """A teacher whose requests failed too often over the whole evaluation stops the run."""
    check = getattr(teacher, "check_failures", None)
    if check is not None:
        check(final=True)


def failed_request_share(evaluation: Mapping) -> float:
    """The share of a teacher's requests that failed (0 for teachers that send none)."""
    stats = evaluation.get("teacher_stats") or {}
    return float(stats.get("failures", 0)) / stats["calls"] if stats.get("calls") else 0.0
