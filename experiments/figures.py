"""The figures of the results files: bars or lines with error bars, in the style of the paper's."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.presets import LABELS
from experiments.results_files import MIN_RUNS_FOR_CI


def error_bars(rows: list[dict], metric: str) -> tuple[list[float], str]:
    """Each row's error bar and the caption that says what it is: the 95% CI half-width over runs
    (seeds), or with fewer than ``MIN_RUNS_FOR_CI`` runs the standard error over all episodes."""
    runs = min((r["runs"] for r in rows), default=0)
    if runs >= MIN_RUNS_FOR_CI:
        errs, caption = [r[f"{metric}_ci95"] for r in rows], f"error bars: 95% CI over {runs} seeds"
    else:
        errs = [r.get(f"{metric}_episode_se", float("nan")) for r in rows]
        caption = (f"error bars: standard error over episodes ({runs} seed{'s' if runs != 1 else ''}: "
                   "too few for an interval over seeds)")
    return [e if np.isfinite(e) else 0.0 for e in errs], caption


def _axis_label(metric: str) -> str:
    return {"success": "success rate", "return": "return"}.get(metric, metric.replace("_", " "))


def bar_figure(rows: list[dict], label_key, metric: str, title: str):
    """Bars with error bars (``error_bars``), one per row, in the style of the paper's figures.

    ``label_key`` names the row field that labels a bar, or is a function of the row."""

    def draw(path: Path) -> None:
        import matplotlib  # optional heavy dependency, only where a figure is drawn

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(1.3 * len(rows) + 2, 3.9))
        label = label_key if callable(label_key) else (lambda r: LABELS.get(r[label_key], str(r[label_key])))
        labels = [label(r) for r in rows]
        means = [r[f"{metric}_mean"] for r in rows]
        errs, caption = error_bars(rows, metric)
        colors = plt.cm.viridis(np.linspace(0.15, 0.85, len(rows)))
        ax.bar(labels, means, yerr=errs, capsize=4, color=colors)
        ax.set_ylabel(_axis_label(metric))
        if metric == "success":
            ax.set_ylim(0, 1.05)
        ax.set_title(title)
        ax.tick_params(axis="x", rotation=20)
        fig.text(0.5, 0.01, caption, ha="center", va="bottom", fontsize=7)
        fig.tight_layout(rect=(0, 0.04, 1, 1))
        fig.savefig(path, format="png", dpi=120)
        plt.close(fig)

    return draw


def line_figure(rows: list[dict], x_key: str, series_key: str | None, metric: str, title: str, xlabel: str):
    """Lines with error bars (``error_bars``): ``metric`` against ``x_key``, one line per
    ``series_key`` value."""

    def draw(path: Path) -> None:
        import matplotlib  # optional heavy dependency, only where a figure is drawn

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.9))
        series = dict.fromkeys(r[series_key] for r in rows) if series_key else [None]
        caption = ""
        for name in series:
            mine = sorted((r for r in rows if series_key is None or r[series_key] == name), key=lambda r: r[x_key])
            err, caption = error_bars(mine, metric)
            ax.errorbar([r[x_key] for r in mine], [r[f"{metric}_mean"] for r in mine], yerr=err, marker="o",
                        capsize=3, label=None if name is None else LABELS.get(name, str(name)))
        ax.set_xlabel(xlabel)
        ax.set_ylabel(_axis_label(metric))
        if metric == "success":
            ax.set_ylim(-0.02, 1.05)
        ax.set_title(title)
        if series_key:
            ax.legend(fontsize=8)
        fig.text(0.5, 0.01, caption, ha="center", va="bottom", fontsize=7)
        fig.tight_layout(rect=(0, 0.04, 1, 1))
        fig.savefig(path, format="png", dpi=120)
        plt.close(fig)

    return draw
