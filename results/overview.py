"""The overview figure: RQ1 and RQ2 of each environment at the paper's protocol (5 runs x 100
episodes), with and without silence training, from the committed result folders under results/,
with the paper's values where its text states them as numbers.

    python results/overview.py                  # writes results/overview.png
    python results/overview.py --out PATH

The folders are read with results/tables.py's loader, so the figure and the tables show the same
rows; ``plotted_data`` returns every plotted value with the folder it came from (the test compares
them with the files).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import uuid
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

HERE = Path(__file__).resolve().parent


def _import_tables():
    """results/tables.py (results/ is no package, and ``import tables`` could find PyTables)."""
    spec = importlib.util.spec_from_file_location("results_tables", HERE / "tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tables = _import_tables()

ENVS = {"homegrid": "HomeGrid", "alfworld": "ALFWorld", "messenger": "Messenger", "metaworld": "MetaWorld"}
SILENCES = (0.0, 0.7)
RQ2_SHOTS = (5, 10, 20)  # every environment; 0 shots (the pre-trained agents) where a folder has it
# The folders behind each panel, per train silence: runs at the paper's protocol with the default
# options only (results/tables.py's tables also show the -e20 runs and the variants). A panel's
# settings or shots may be split over folders. ALFWorld's RQ2 with silence training ran at 5 x 20 only.
FOLDERS = {
    "rq1": {env: {0.0: (f"rq1-{env}",), 0.7: (f"rq1-{env}-s0.7",)} for env in ENVS},
    "rq2": {"homegrid": {0.0: ("rq2-homegrid",), 0.7: ("rq2-homegrid-s0.7",)},
            "alfworld": {0.0: ("rq2-alfworld", "rq2-alfworld-poolh-poolf")},
            "messenger": {0.0: ("rq2-messenger",), 0.7: ("rq2-messenger-s0.7",)},
            "metaworld": {0.0: ("rq2-metaworld", "rq2-metaworld-0shot"), 0.7: ("rq2-metaworld-s0.7",)}},
}
# The paper's RQ1 and RQ2 figures (labels hypo1 and fig:hypo2 in its LaTeX source) give no numbers;
# its text states these: the appendix "Performance under aligned language type with training", its
# table (tab:aligned_eval; Table 3 by the order of the source's tables), column "Online GPT Eval",
# which its caption calls the results of the main section: HomeGrid RQ1, and Messenger RQ2 at 20
# shots. They are rewards, the paper's metric (section "Metric": 1 on task completion, plus sub-goal
# rewards in HomeGrid and ALFWorld), not the success rates plotted here. (The introduction's averages
# over the four environments, 37.95% / 47.81% / 57.95%, belong to no one panel.)
PAPER = {
    "rq1": {"homegrid": {"none": 0.212, "template_h": 0.246, "template_f": 0.262, "template_hf": 0.285, "pool_hf": 0.442}},
    "rq2": {"messenger": {20: {"none": 0.270, "pool_h": 0.378, "pool_f": 0.464, "pool_hf": 0.608}}},
}
PAPER_LABEL = "paper: its reward, not success (appendix aligned table, online GPT)"
PROTOCOL = "5 runs x 100 episodes, mean and 95% CI over the runs"


class InputError(ValueError):
    """A result folder the figure needs is missing or is not a run at the paper's protocol."""


def make_command(name: str, again: bool = False) -> str:
    """How to make folder ``name`` (``again``: one that is there), from its line of results/sweep.txt,
    which results/sweep.sh runs for each folder without a command.txt."""
    sweep = HERE / "sweep.txt"
    text = sweep.read_text() if sweep.is_file() else ""
    lines = [l.split(maxsplit=1) for l in text.splitlines() if l.split()[:1] == [name]]
    run = f": `{lines[0][1]}`" if lines else ""  # the first: sweep.sh skips a name's later lines once it made the folder
    start = f"remove results/{name}/, then from the repository root `bash results/sweep.sh`" if again else \
        "from the repository root, `bash results/sweep.sh`"
    return f"{start} makes it with its line of results/sweep.txt{run}"


def check_folders() -> None:
    """Every folder the figure reads exists, before any is read."""
    for rq in FOLDERS.values():
        for by_silence in rq.values():
            for names in by_silence.values():
                for name in names:
                    for file in ("results.json", "command.txt"):
                        if not (tables.HERE / name / file).is_file():
                            raise InputError(f"no {file} in results/{name}/ (results/overview.py plots it): "
                                         f"{make_command(name, again=(tables.HERE / name).exists())}")


def check_protocol(name: str, results: dict, env: str, silence: float, command: str) -> None:
    """The folder holds ``env`` trained at ``silence``, evaluated at 5 runs x 100 episodes with the
    default options, as the panel says."""
    where = f"results/{name}/results.json"
    if results["env"] != env or results.get("train_silence", 0) != silence:
        raise InputError(f"env {results['env']}, train silence {results.get('train_silence', 0)} in {where}: "
                         f"the figure reads {env} at {silence} here; fix FOLDERS in results/overview.py")
    sizes = {(r["runs"], r["episodes_per_run"]) for r in results["rows"]} | {(len(results["seeds"]), results["eval_episodes"])}
    if sizes != {(5, 100)} or tables.variant(results, command):
        raise InputError(f"runs x episodes {sorted(sizes)}{tables.variant(results, command)} in {where}: the figure shows "
                         f"5 x 100 runs with default options only; fix FOLDERS in results/overview.py or {make_command(name, again=True)}")


def point(row: dict, name: str) -> dict:
    return {"mean": row["success_mean"], "ci95": row["success_ci95"], "folder": name}


def plotted_data() -> dict:
    """Every value the figure plots: ``{"rq1": {env: {silence: {setting: point}}}, "rq2": {env:
    {silence: {setting: {shots: point}}}}}``, a point being success's mean and 95% CI half-width
    over the runs and the folder it came from. RQ1 rows are the own test split's (a --voice-pool
    run also has new-voice rows)."""
    check_folders()
    data = {"rq1": {}, "rq2": {}}
    for rq, by_env in FOLDERS.items():
        for env, by_silence in by_env.items():
            for silence, names in by_silence.items():
                panel = data[rq].setdefault(env, {}).setdefault(silence, {})
                for name in names:
                    results, info = tables.load(name)
                    check_protocol(name, results, env, silence, info["command"])
                    for row in results["rows"]:
                        if rq == "rq1" and row.get("wording", "own split") == "own split":
                            key, into, what = row["setting"], panel, tables.LABELS[row["setting"]]
                        elif rq == "rq2":
                            key, into = row["shots"], panel.setdefault(row["setting"], {})
                            what = f"{tables.LABELS[row['setting']]} at {row['shots']} shots"
                        else:
                            continue
                        if key in into:
                            raise InputError(f"{what} both in results/{name}/ and in results/{into[key]['folder']}/: "
                                             "keep one of them in FOLDERS in results/overview.py")
                        into[key] = point(row, name)
                if rq == "rq1":
                    missing = [tables.LABELS[s] for s in tables.ORDER["rq1"] if s not in panel]
                else:
                    missing = [f"{tables.LABELS[s]} at {n} shots" for s in tables.ORDER["rq2"] for n in RQ2_SHOTS
                               if n not in panel.get(s, {})]
                if missing:
                    fix = (make_command(names[0], again=True) if len(names) == 1
                           else "remove them, then `bash results/sweep.sh` makes them again with their lines of results/sweep.txt")
                    raise InputError(f"no {', '.join(missing)} in {', '.join(f'results/{n}/' for n in names)}: "
                                     f"the figure needs every setting; {fix}")
    return data


def upper(values, paper=()) -> float:
    """A panel's y limit: room above the highest interval or paper value."""
    top = max([p["mean"] + p["ci95"] for p in values] + list(paper))
    return min(1.0, 0.1 * np.ceil(top * 11))


SILENCE_STYLE = {0.0: {"label": "feedback at every training step (as the paper)", "bar": {"facecolor": "#3b6ea8"},
                       "line": {"linestyle": "-", "hollow": False}},
                 0.7: {"label": "silence training (--train-silence 0.7: none on 70% of steps)",
                       "bar": {"facecolor": "#9ec3e6", "hatch": "//", "edgecolor": "#3b6ea8"},
                       "line": {"linestyle": "--", "hollow": True}}}
LANGUAGE_COLORS = {"none": "#555555", "pool_h": "#7b3294", "pool_f": "#e08214", "pool_hf": "#1b9e77"}
RQ1_TICKS = {"none": "no\nlanguage", "template_h": "template\nH", "template_f": "template\nF",
             "template_hf": "template\nH+F", "pool_hf": "pool\nH+F"}


def draw_rq1(ax, env: str, by_silence: dict) -> None:
    """A bar per setting and train silence, the two silences side by side; the paper's value (its
    training had no silence) as a line across the pair."""
    settings = tables.ORDER["rq1"]
    x = np.arange(len(settings))
    width = 0.38
    for i, silence in enumerate(SILENCES):
        points = [by_silence[silence][s] for s in settings]
        ax.bar(x + (i - 0.5) * width, [p["mean"] for p in points], width, yerr=[p["ci95"] for p in points],
               capsize=2.5, error_kw={"elinewidth": 0.9}, **SILENCE_STYLE[silence]["bar"])
    paper = PAPER["rq1"].get(env, {})
    for j, setting in enumerate(settings):
        if setting in paper:
            ax.plot([j - width, j + width], [paper[setting]] * 2, color="#b2182b", linewidth=2.4, solid_capstyle="butt")
    ax.set_xticks(x, [RQ1_TICKS[s] for s in settings], fontsize=8)
    ax.set_ylim(0, upper([p for s in SILENCES for p in by_silence[s].values()], paper.values()))
    ax.set_title(f"{ENVS[env]}: RQ1, seen tasks", fontsize=11)


def draw_rq2(ax, env: str, by_silence: dict) -> None:
    """A line per pre-training language and train silence (dashed with silence training); each
    language's points sit a little off its shot count, so the error bars stay apart."""
    settings = tables.ORDER["rq2"]
    offsets = dict(zip(settings, np.linspace(-0.45, 0.45, len(settings))))  # keeps the error bars apart
    shots_seen = set()
    for silence, by_setting in by_silence.items():
        for setting in settings:
            shots = sorted(by_setting[setting])
            shots_seen |= set(shots)
            points = [by_setting[setting][n] for n in shots]
            style = SILENCE_STYLE[silence]["line"]
            ax.errorbar(np.array(shots) + offsets[setting], [p["mean"] for p in points], yerr=[p["ci95"] for p in points],
                        color=LANGUAGE_COLORS[setting], marker="o", markersize=4, capsize=2, linewidth=1.3,
                        elinewidth=0.8, linestyle=style["linestyle"],
                        markerfacecolor="white" if style["hollow"] else LANGUAGE_COLORS[setting])
    paper = PAPER["rq2"].get(env, {})
    for shots, values in paper.items():
        for setting, value in values.items():
            ax.plot(shots + offsets[setting], value, marker="*", markersize=11, color=LANGUAGE_COLORS[setting],
                    markeredgecolor="black", markeredgewidth=0.8, linestyle="none")
    missing = [s for s in SILENCES if s not in by_silence]
    if missing:
        ax.text(0.97, 0.97, f"train silence {', '.join(f'{s:g}' for s in missing)}:\nno 5 x 100 run",
                transform=ax.transAxes, ha="right", va="top", fontsize=8.5, color="#444444")
    ax.set_xticks(sorted(shots_seen))
    ax.tick_params(axis="x", labelsize=9)
    ax.set_xlim(min(shots_seen) - 1.5, max(shots_seen) + 1.5)
    values = [p for by_setting in by_silence.values() for by_shots in by_setting.values() for p in by_shots.values()]
    ax.set_ylim(0, upper(values, [v for vs in paper.values() for v in vs.values()]))
    ax.set_xlabel("adaptation trajectories (shots)", fontsize=9.5)
    ax.set_title(f"{ENVS[env]}: RQ2, unseen task", fontsize=11)


def draw(data: dict) -> Figure:
    fig = Figure(figsize=(13.5, 8.4), dpi=100, layout="constrained")
    fig.suptitle(f"Success rate per environment at the paper's protocol ({PROTOCOL})", fontsize=13)
    top, bottom = fig.subfigures(2, 1, height_ratios=(1, 1.05))
    for sub, rq, draw_panel in ((top, "rq1", draw_rq1), (bottom, "rq2", draw_rq2)):
        axes = sub.subplots(1, len(ENVS))
        for ax, env in zip(axes, ENVS):
            draw_panel(ax, env, data[rq][env])
            ax.tick_params(axis="y", labelsize=9)
            ax.grid(axis="y", linewidth=0.4, alpha=0.5)
            ax.set_axisbelow(True)
        axes[0].set_ylabel("success rate", fontsize=10)
    silence = [Patch(label=SILENCE_STYLE[s]["label"], **SILENCE_STYLE[s]["bar"]) for s in SILENCES]
    top.legend(handles=silence + [Line2D([], [], color="#b2182b", linewidth=2.4, label=PAPER_LABEL)],
               loc="outside lower center", ncols=3, fontsize=9, frameon=False)
    languages = [Line2D([], [], color=c, marker="o", markersize=4, label=f"pre-trained with {tables.LABELS[s]}")
                 for s, c in LANGUAGE_COLORS.items()]
    lines = [Line2D([], [], color="#555555", marker="o", markersize=4, label=f"train silence {s:g}",
                    linestyle=SILENCE_STYLE[s]["line"]["linestyle"],
                    markerfacecolor="white" if SILENCE_STYLE[s]["line"]["hollow"] else "#555555") for s in SILENCES]
    paper = Line2D([], [], color="#999999", marker="*", markersize=11, markeredgecolor="black", linestyle="none",
                   label="paper at 20 shots (its reward)")
    bottom.legend(handles=languages + lines + [paper], loc="outside lower center", ncols=4, fontsize=9, frameon=False)
    return fig


def write_png(fig: Figure, out: Path) -> None:
    """Atomically: a reader never sees half a picture, and a failed run leaves the old one."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{uuid.uuid4().hex[:6]}.tmp")
    try:
        fig.savefig(tmp, format="png")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE / "overview.png", help="where to write the PNG")
    args = parser.parse_args(argv)
    try:
        if args.out.is_dir():
            raise InputError(f"a folder in --out {args.out}: give the PNG's file name, e.g. --out {args.out / 'overview.png'}")
        data = plotted_data()
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2)
    write_png(draw(data), args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
