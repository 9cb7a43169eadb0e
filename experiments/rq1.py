"""RQ1: which training language gives the best agent on seen tasks?

Generates (or reuses) one set of trajectories, words it five ways (no language, template H,
template F, template H+F, pool H+F), trains one agent per setting and seed, and evaluates all of
them with the same online teacher on held-out episode seeds.

    python -m experiments.rq1 --env messenger --preset smoke
"""
from __future__ import annotations

from experiments.common import (RQ1_SETTINGS, Context, Results, UsageError, add_teacher_args, bar_figure,
                                base_parser, check_common, main_guard)


def parse(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    add_teacher_args(p)
    p.add_argument("--settings", nargs="+", default=list(RQ1_SETTINGS), help="training-language settings to compare")
    args = p.parse_args(argv)
    check_common(args)
    from envs.language import SETTINGS

    bad = [s for s in args.settings if s not in SETTINGS]
    if bad:
        raise UsageError(f"unknown language setting(s) {bad}; choose from {', '.join(SETTINGS)}")
    return args


def run(argv=None) -> dict:
    args = parse(argv)
    ctx = Context(args, "rq1")
    num = args.trajectories or ctx.sizes.rq1_trajectories
    datasets = ctx.datasets("rq1", num, args.settings)
    results = Results(ctx)
    for setting in args.settings:
        agent = ctx.agent(f"rq1-{setting}", datasets[setting])
        results.add({"setting": setting, "teacher": args.teacher}, ctx.evaluation(agent, "rq1", args.teacher))
    meta = {"env": args.env, "preset": args.preset, "trajectories": num, "seeds": list(ctx.seeds),
            "eval_episodes": ctx.eval_episodes, "teacher": args.teacher}
    return results.write(meta, bar_figure(results.rows, "setting", "success",
                                          f"RQ1 {args.env}: seen tasks ({args.teacher} teacher)"))


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
