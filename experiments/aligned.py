"""Aligned evaluation (the paper's appendix table): each agent evaluated with the language type
it was trained on (and, for RQ2, adapted with it too), beside the online-teacher evaluation.

    python -m experiments.aligned --env homegrid --rq 1
    python -m experiments.aligned --env messenger --rq 2 --shots 20
"""
from __future__ import annotations

from experiments.command_line import add_teacher_args, base_parser
from experiments.error_exit import UsageError, main_guard
from experiments.figures import bar_figure
from experiments.input_checks import check_common
from experiments.presets import LABELS, RQ1_SETTINGS, RQ2_SETTINGS
from experiments.results_files import Results
from experiments.run_directory import RunDirectory
from experiments.rq2 import adapted_agents, check_shots


def parse(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    add_teacher_args(p)
    p.add_argument("--rq", type=int, default=1, help="1: seen tasks; 2: unseen task after adaptation")
    p.add_argument("--shots", type=int, default=20, help="adaptation trajectories (RQ2)")
    args = p.parse_args(argv)
    check_common(args)
    if args.rq not in (1, 2):
        raise UsageError(f"--rq must be 1 or 2, got {args.rq}")
    check_shots([args.shots])
    return args


def run(argv=None) -> dict:
    args = parse(argv)
    ctx = RunDirectory(args, "aligned")
    results = Results(ctx)

    def add(setting, agent, task_set):
        aligned = ctx.evaluation(agent, task_set, "none") if setting == "none" else \
            ctx.evaluation(agent, task_set, "aligned", {"setting": setting})
        online = ctx.evaluation(agent, task_set, args.teacher)
        for kind, evaluation in (("aligned", aligned), (args.teacher, online)):
            results.add({"setting": setting, "evaluation": kind}, evaluation)

    if args.rq == 1:
        num = args.trajectories or ctx.sizes.rq1_trajectories
        datasets = ctx.datasets("rq1", num, RQ1_SETTINGS)
        for setting in RQ1_SETTINGS:
            add(setting, ctx.agent(f"rq1-{setting}", datasets[setting]), "rq1")
    else:
        # Aligned: adapt with each agent's own language; online: the paper's pool-H+F adaptation.
        own, num = adapted_agents(ctx, RQ2_SETTINGS, [args.shots], adapt_setting=None)
        paper, _ = adapted_agents(ctx, RQ2_SETTINGS, [args.shots], adapt_setting="pool_hf")
        for setting in RQ2_SETTINGS:
            agent = own[(setting, args.shots)]
            evaluation = ctx.evaluation(agent, "rq2_adapt", "none") if setting == "none" else \
                ctx.evaluation(agent, "rq2_adapt", "aligned", {"setting": setting})
            online = ctx.evaluation(paper[(setting, args.shots)], "rq2_adapt", args.teacher)
            for kind, ev in (("aligned adapt & eval", evaluation), (args.teacher, online)):
                results.add({"setting": setting, "evaluation": kind}, ev)
    meta = {"env": args.env, "preset": args.preset, "rq": args.rq, "seeds": list(ctx.seeds),
            "eval_episodes": ctx.eval_episodes, "teacher": args.teacher, **({"shots": args.shots} if args.rq == 2 else {})}
    return results.write(meta, bar_figure(results.rows, lambda r: f"{LABELS[r['setting']]}\n({r['evaluation']})",
                                          "success", f"{args.env} RQ{args.rq}: aligned vs online evaluation"))


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
