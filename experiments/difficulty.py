"""Efficiency gain against task difficulty (the paper's scatter with a quadratic fit).

Efficiency is the path-weighted return r * L* / max(L, L*). For each task configuration, the gain
is the pool-H+F agent's mean efficiency minus the no-language agent's, and the difficulty is one
minus the no-language agent's success rate there (the paper ranks by that success: lower = harder).

A configuration is the environment's label of an episode (``--configuration label``: its
``configuration`` where it gives one, else the task description; HomeGrid groups by task, and
Messenger's and ALFWorld's descriptions name one game each), or each evaluation game, the same
episode seed across the runs (``--configuration game``; MetaWorld, whose one task text would make a
single configuration). MetaWorld is evaluated here with its clean expert run at each reset, for the
expert path length the efficiency needs (``EXPERT_LENGTH_ENV_KWARGS``; an evaluation of its own).
The paper's quadratic fit needs at least 3 configurations: with fewer the command fails and says
why, rather than write a table without a fit.

    python -m experiments.difficulty --env homegrid
    python -m experiments.difficulty --env metaworld --configuration game
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments.checked_files import write_atomic, write_json
from experiments.command_line import add_teacher_args, base_parser
from experiments.error_exit import main_guard
from experiments.input_checks import check_common
from experiments.presets import EXPERT_LENGTH_ENV_KWARGS
from experiments.results_files import csv_text
from experiments.run_directory import RunDirectory
from ltdt_jax.errors import RunError


def parse(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    add_teacher_args(p)
    p.add_argument("--configuration", choices=("label", "game"), default="label",
                   help="what a configuration is: the environment's label (else the task description) "
                        "or each evaluation game across the runs")
    # 1: a configuration that is one game (Messenger's descriptions) has one episode per run, and
    # was skipped at the earlier default of 2, leaving no configuration at all.
    p.add_argument("--min-episodes", type=int, default=1, help="skip configurations with fewer episodes per run")
    args = p.parse_args(argv)
    check_common(args)
    return args


def per_configuration(evaluation, by: str = "label") -> dict[str, dict[str, float]]:
    groups = defaultdict(list)
    for e in evaluation["episodes"]:
        groups[e["configuration"] if by == "label" else f"game {e['episode_seed']}"].append(e)

    def efficiency(es):  # NaN where no episode has an expert length
        values = np.array([e["path_weighted_return"] for e in es], float)
        return float(values[np.isfinite(values)].mean()) if np.isfinite(values).any() else float("nan")

    return {c: {"success": float(np.mean([e["success"] for e in es])), "efficiency": efficiency(es),
                "episodes": len(es)} for c, es in groups.items()}


def run(argv=None) -> dict:
    args = parse(argv)
    ctx = RunDirectory(args, "difficulty")
    num = args.trajectories or ctx.sizes.rq1_trajectories
    datasets = ctx.datasets("rq1", num, ["none", "pool_hf"])
    expert = EXPERT_LENGTH_ENV_KWARGS.get(args.env)  # L*, for the path-weighted return (MetaWorld)
    base = per_configuration(ctx.evaluation(ctx.agent("rq1-none", datasets["none"]), "rq1", args.teacher,
                                            env_overrides=expert), args.configuration)
    lang = per_configuration(ctx.evaluation(ctx.agent("rq1-pool_hf", datasets["pool_hf"]), "rq1", args.teacher,
                                            env_overrides=expert), args.configuration)
    rows, undefined = [], 0
    for config in sorted(set(base) & set(lang)):
        if min(base[config]["episodes"], lang[config]["episodes"]) < args.min_episodes * len(ctx.seeds):
            continue
        if not (np.isfinite(base[config]["efficiency"]) and np.isfinite(lang[config]["efficiency"])):
            undefined += 1  # no episode with an expert length (the expert found no path): no efficiency
            continue
        rows.append({"configuration": config, "difficulty": 1.0 - base[config]["success"],
                     "no_language_success": base[config]["success"],
                     "efficiency_gain": lang[config]["efficiency"] - base[config]["efficiency"],
                     "episodes": base[config]["episodes"]})
    x = np.array([r["difficulty"] for r in rows])
    if len(rows) < 3 or np.ptp(x) == 0:
        sizes = sorted(g["episodes"] for g in base.values())
        raise RunError(
            f"{len(rows)} task configuration(s) with at least --min-episodes {args.min_episodes} episode(s) per run "
            f"and {len(set(x.tolist()))} distinct difficulties in {args.env} (--configuration {args.configuration}: "
            f"{len(base)} configurations of {sizes[0] if sizes else 0}-{sizes[-1] if sizes else 0} episodes over "
            f"{len(ctx.seeds)} runs, {undefined} of them left out for want of an expert path length, without which "
            "the path-weighted return is undefined); the quadratic fit needs 3 configurations of different "
            "difficulty: try --configuration game, more --eval-episodes or a lower --min-episodes")
    fit = np.polyfit(x, np.array([r["efficiency_gain"] for r in rows]), 2).tolist()
    if not np.all(np.isfinite(fit)):
        raise RunError(f"the quadratic fit of {args.env}'s efficiency gains is not finite ({fit}); nothing was written")
    meta = {"env": args.env, "preset": args.preset, "trajectories": num, "seeds": list(ctx.seeds),
            "eval_episodes": ctx.eval_episodes, "teacher": args.teacher, "configuration": args.configuration,
            "min_episodes": args.min_episodes,
            "configurations_without_expert_length": undefined, "quadratic_fit": fit,
            "configurations": len(rows), **ctx.protocol(), "timings_s": ctx.times.report()}
    write_json(ctx.run_dir / "results.json", {"command": "difficulty", **meta, "rows": rows})
    _write_outputs(ctx.run_dir, rows, meta, fit, args.env)
    print((ctx.run_dir / "summary.md").read_text())
    return {"run_dir": ctx.run_dir, "rows": rows, "fit": fit}


def _write_outputs(run_dir: Path, rows, meta, fit, env):

    write_atomic(run_dir / "results.csv", csv_text(rows))
    write_atomic(run_dir / "episodes.csv", csv_text(rows))
    lines = [f"# difficulty: {env} ({meta['preset']})", "",
             f"{len(rows)} task configurations (--configuration {meta['configuration']}"
             + (f"; {meta['configurations_without_expert_length']} more without an expert path length, left out"
                if meta["configurations_without_expert_length"] else "") + "); quadratic fit of gain "
             "on difficulty: " + " ".join(f"{c:+.3f}x^{2 - i}" for i, c in enumerate(fit)), "",
             "| configuration | difficulty (1 - no-language success) | efficiency gain |", "|---|---|---|"]
    for r in sorted(rows, key=lambda r: r["difficulty"]):
        lines.append(f"| {r['configuration'][:60]} | {r['difficulty']:.3f} | {r['efficiency_gain']:+.3f} |")
    write_atomic(run_dir / "summary.md", "\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    x = np.array([r["difficulty"] for r in rows])
    y = np.array([r["efficiency_gain"] for r in rows])
    ax.scatter(x, y, s=14, alpha=0.7)
    grid = np.linspace(x.min(), x.max(), 100)
    ax.plot(grid, np.polyval(fit, grid), color="C3", label="quadratic fit")
    ax.legend(fontsize=8)
    ax.axhline(0, color="grey", lw=0.5)
    ax.set_xlabel("task difficulty (1 - no-language success rate)")
    ax.set_ylabel("efficiency gain (path-weighted return)")
    ax.set_title(f"{env}: efficiency gain vs difficulty")
    fig.tight_layout()
    tmp = run_dir / ".figure.tmp.png"
    fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    tmp.replace(run_dir / "figure.png")


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
