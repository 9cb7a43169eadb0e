"""A command's results files: results.json, results.csv, episodes.csv and summary.md (+ figure.png)."""
from __future__ import annotations

import csv
import io
import os
import uuid
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from experiments.checked_files import write_atomic, write_json
from experiments.run_directory import RunDirectory
from experiments.teacher_options import failed_request_share, teacher_columns


class Results:
    """A command's results: one summary row per evaluated condition and its per-episode rows,
    written together at the end (``write_results``)."""

    def __init__(self, ctx: RunDirectory):
        self.ctx, self.rows, self.episodes = ctx, [], []

    def add(self, label: Mapping[str, Any], evaluation: Mapping) -> None:
        columns = teacher_columns(evaluation, self.ctx.spec)
        label = dict(label, **{k: v for k, v in columns.items() if k not in label})
        self.rows.append(summary_row(label, evaluation))
        self.episodes += episode_rows(label, evaluation)

    def write(self, meta: Mapping, figure: Callable[[Path], None] | None = None) -> dict:
        """Every results file, then the summary table on stdout; what ``run`` returns."""
        ctx = self.ctx
        meta = {**meta, **ctx.protocol(), "timings_s": ctx.times.report()}
        write_results(ctx.run_dir, ctx.command, self.rows, self.episodes, meta, figure)
        print((ctx.run_dir / "summary.md").read_text())
        return {"run_dir": ctx.run_dir, "rows": self.rows}


def write_results(run_dir: Path, command: str, rows: list[dict], episodes: list[dict], meta: Mapping,
                  figure: Callable[[Path], None] | None = None, metric: str = "return") -> None:
    """results.json / results.csv / episodes.csv / summary.md (+ figure.png), all atomically."""
    write_json(run_dir / "results.json", {"command": command, **meta, "rows": rows, "episodes": episodes})
    write_atomic(run_dir / "results.csv", csv_text(rows))
    write_atomic(run_dir / "episodes.csv", csv_text(episodes))
    write_atomic(run_dir / "summary.md", summary_markdown(command, rows, meta, metric))
    if figure is not None:
        tmp = run_dir / f".figure.{uuid.uuid4().hex[:6]}.png"
        figure(tmp)
        os.replace(tmp, run_dir / "figure.png")


def csv_text(rows: list[dict]) -> str:
    """Rows as CSV, a column per key in order of appearance (nothing without rows)."""
    if not rows:
        return ""
    fields = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def summary_row(label: Mapping[str, Any], evaluation: Mapping) -> dict:
    """A results row: labels plus mean / std / ci95 over runs of each metric."""
    row = dict(label)
    for metric, s in evaluation["overall"].items():
        row[f"{metric}_mean"] = s["mean"]
        row[f"{metric}_std"] = s["std"]
        row[f"{metric}_ci95"] = s["ci95"]
    row["teacher_failed_requests"] = failed_request_share(evaluation)
    row["runs"] = evaluation["overall"]["return"]["n"]
    row["episodes_per_run"] = len(evaluation["episodes"]) // max(row["runs"], 1)
    for metric in ("return", "success"):  # the error bar of a figure with fewer than 3 runs
        values = np.array([e[metric] for e in evaluation["episodes"]], float)
        row[f"{metric}_episode_se"] = float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else float("nan")
    return row


def episode_rows(label: Mapping[str, Any], evaluation: Mapping) -> list[dict]:
    return [dict(label, **e) for e in evaluation["episodes"]]


def summary_markdown(command: str, rows: list[dict], meta: Mapping, metric: str) -> str:
    # Every row's labels, in order of appearance: rows of different teachers have different options.
    label_keys = [k for k in dict.fromkeys(k for r in rows for k in r)
                  if not any(k.endswith(s) for s in ("_mean", "_std", "_ci95", "_episode_se"))
                  and k not in ("runs", "episodes_per_run", "teacher_failed_requests")]
    lines = [f"# {command}: {meta.get('env', '')} ({meta.get('preset', '')})", ""]
    lines.append(" ".join(f"{k}={v}" for k, v in meta.items() if k not in ("env", "preset")))
    lines.append("")
    head = label_keys + ["return", "success", "path-weighted", "runs x episodes"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))

    few_runs = bool(rows) and min(r["runs"] for r in rows) < MIN_RUNS_FOR_CI

    def cell(row, m):
        if not np.isfinite(row[f"{m}_mean"]):
            return "n/a"  # the path-weighted return where no episode had an expert length
        err = row.get(f"{m}_episode_se" if few_runs else f"{m}_ci95")
        err_text = "" if err is None or not np.isfinite(err) else f" ± {err:.3f}"
        return f"{row[f'{m}_mean']:.3f}{err_text}"

    for row in rows:
        lines.append("| " + " | ".join([str(row.get(k, "")) for k in label_keys] + [
            cell(row, "return"), cell(row, "success"), cell(row, "path_weighted_return"),
            f"{row['runs']} x {row['episodes_per_run']}"]) + " |")
    lines.append("")
    if few_runs:
        lines.append("Mean over runs (seeds); ± is the standard error over all episodes (fewer than "
                     f"{MIN_RUNS_FOR_CI} runs: a confidence interval over runs would be meaningless).")
    else:
        lines.append("Mean over runs (seeds); ± is the 95% confidence half-width over runs.")
    lines.append(failed_requests_line(rows))
    if any(not np.isfinite(r["path_weighted_return_mean"]) for r in rows):
        lines.append("Path-weighted: n/a where no episode had the expert's path length (MetaWorld's evaluations "
                     "run no clean expert; `difficulty` asks for it).")
    if meta.get("preset") == "smoke":
        lines += ["", SMOKE_PLUMBING]
    return "\n".join(lines) + "\n"


SMOKE_PLUMBING = ("This is the smoke preset, a plumbing check: at its sizes the ordering of the settings is noise "
                  "and this table supports no conclusion; `--preset medium` gives the README's results.")


MIN_RUNS_FOR_CI = 3  # below this, a t-interval over runs is meaningless: figures show the episode SE


def failed_requests_line(rows: list[dict]) -> str:
    shares = [r.get("teacher_failed_requests", 0.0) for r in rows]
    return f"Failed teacher requests: at most {max(shares, default=0.0):.1%} of an evaluation's requests."
