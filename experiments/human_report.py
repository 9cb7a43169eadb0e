"""Summarise people's teaching recordings (``experiments.teach --record-dir DIR``, or ``--web``).

    python -m experiments.human_report runs/teach-recordings [--out report.md]

Markdown to stdout: per agent (checkpoint and seed index) the episodes, success rate and mean
return; how people spoke (words per sentence, share of silent steps); and the sentences they
typed by step kind. A sentence at step t follows the agent's action at step t - 1, so its kind
comes from that action: "first step" (t = 0, guidance before any action), "on track" (the
agent did what the expert would have done) or "after a mistake" (it did not).

Whatever was typed is reported as text: control characters and line separators are written as
``\\uXXXX`` and Markdown's special characters are backslash-escaped (``experiments.plain_text``), so
neither ``report.md`` nor the terminal interprets a sentence (no image is fetched, no escape
sequence reaches the terminal). A recording's lines end at "\\n" alone: a sentence may hold U+2028.
"""
from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

from experiments.error_exit import UsageError, main_guard
from experiments.plain_text import markdown

REQUIRED = ("env", "checkpoint", "agent", "seed", "step", "sentence", "action", "expert_action", "reward", "success")
KINDS = ("first step", "on track", "after a mistake", "expert unknown")
SHOWN_SENTENCES = 20  # per kind; the rest are counted


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("recordings", type=Path, help="the folder of JSONL recordings (teach --record-dir)")
    p.add_argument("--out", type=Path, default=None, help="also write the report to this file")
    return p.parse_args(argv)


def read_episodes(folder: Path) -> list[list[dict]]:
    """Every recording in ``folder`` as its list of step lines, in file-name order; a UsageError
    names the file and line of anything unreadable."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UsageError(f"recordings folder {folder} does not exist; pass the --record-dir of "
                         "python -m experiments.teach")
    files = sorted(folder.glob("*.jsonl"))
    if not files:
        raise UsageError(f"no recordings (*.jsonl) in {folder}; teach an agent with "
                         f"python -m experiments.teach --record-dir {folder} first")
    episodes = []
    for path in files:
        lines = []
        # Split at "\n" only, as EpisodeRecorder writes: splitlines() would also split inside a
        # sentence at U+2028, U+2029 or U+0085, which JSON leaves as typed.
        for number, raw in enumerate(path.read_text(encoding="utf-8").split("\n"), start=1):
            if not raw:  # after the last line's "\n"
                continue
            try:
                line = json.loads(raw)
            except json.JSONDecodeError as err:
                raise UsageError(f"{path} line {number} is not valid JSON ({err.msg}); delete that line "
                                 "(an interrupted write leaves at most the last one broken) or move the file") from err
            missing = [k for k in REQUIRED if not isinstance(line, dict) or k not in line]
            if missing:
                raise UsageError(f"{path} line {number} lacks {', '.join(missing)}: not a teaching recording; "
                                 "move it out of the folder")
            lines.append(line)
        if lines:
            episodes.append(lines)
    return episodes


def step_kind(previous: dict | None) -> str:
    """The kind of a step, from the line of the step before it (None at the first step)."""
    if previous is None:
        return "first step"
    if previous["expert_action"] is None:
        return "expert unknown"
    same = np.array_equal(np.reshape(previous["action"], -1), np.reshape(previous["expert_action"], -1))
    return "on track" if same else "after a mistake"


def report(episodes: list[list[dict]]) -> str:
    per_agent = collections.defaultdict(list)
    for lines in episodes:
        first = lines[0]
        per_agent[(first.get("agent_name", "?"), first["agent"], first["checkpoint"])].append(lines)
    out = ["# Teaching recordings", "", f"{len(episodes)} episode(s), {sum(map(len, episodes))} step(s).", "",
           "## Agents", "", "| agent | seed index | checkpoint | episodes | finished | success rate | mean return |",
           "|---|---|---|---|---|---|---|"]
    for (name, index, checkpoint), runs in sorted(per_agent.items(), key=lambda kv: (str(kv[0][0]), kv[0][1], kv[0][2])):
        success = np.mean([any(line["success"] for line in run) for run in runs])
        mean_return = np.mean([sum(line["reward"] for line in run) for run in runs])
        finished = sum(bool(run[-1].get("done")) for run in runs)
        out.append(f"| {markdown(name)} | {markdown(index)} | {markdown(checkpoint)} | {len(runs)} | {finished} | "
                   f"{success:.2f} | {mean_return:.3f} |")
    out.append("")
    out.append("(An episode the person stopped or closed counts as not finished; it is a success only if "
               "the task was done before.)")

    sentences = [line["sentence"].strip() for lines in episodes for line in lines]
    spoken = [s for s in sentences if s]
    words = np.mean([len(s.split()) for s in spoken]) if spoken else float("nan")
    hinted = sum(bool(line.get("hints")) for lines in episodes for line in lines)  # older recordings have none
    out += ["", "## How people spoke", "",
            f"- mean words per sentence (silent steps left out): {words:.2f}",
            f"- silent steps: {len(sentences) - len(spoken)} of {len(sentences)} "
            f"({(len(sentences) - len(spoken)) / len(sentences):.0%})",
            f"- steps taught after asking for the expert's hint: {hinted} of {len(sentences)}",
            "", "## Sentences by step kind", "",
            "| step kind | steps | silent | sentences typed (count) |", "|---|---|---|---|"]
    by_kind = collections.defaultdict(list)
    for lines in episodes:
        for previous, line in zip([None, *lines[:-1]], lines):
            by_kind[step_kind(previous)].append(line["sentence"].strip())
    for kind in KINDS:
        typed = by_kind.get(kind)
        if not typed:
            continue
        counts = collections.Counter(s for s in typed if s).most_common()
        shown = "; ".join(f'"{markdown(s)}" ({n})' for s, n in counts[:SHOWN_SENTENCES]) or "(none)"
        if len(counts) > SHOWN_SENTENCES:
            shown += f"; and {len(counts) - SHOWN_SENTENCES} more"
        out.append(f"| {kind} | {len(typed)} | {typed.count('')} | {shown} |")
    return "\n".join(out) + "\n"


def run(argv=None) -> str:
    args = parse(argv)
    text = report(read_episodes(args.recordings))
    print(text, end="")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8")
    return text


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
