"""RQ2: which pre-training language adapts fastest to an unseen task?

Pre-trains four agents (no language, pool H, pool F, pool H+F) on the seen tasks, adapts each on
N trajectories of the unseen task worded with pool H+F (as the paper does for every agent), and
evaluates them on the unseen task with the online teacher.

    python -m experiments.rq2 --env messenger --shots 5 10 20
    python -m experiments.rq2 --env metaworld --shots 0      # the pre-trained agents, not adapted
"""
from __future__ import annotations

from experiments.command_line import add_teacher_args, base_parser
from experiments.error_exit import UsageError, main_guard
from experiments.figures import line_figure
from experiments.input_checks import check_common
from experiments.presets import ADAPT_SEED_OFFSET, RQ2_SETTINGS
from experiments.results_files import Results
from experiments.run_directory import RunDirectory


DRAW_STRIDE, MAX_DRAW = 10_000, 99  # a draw tries at most 20 seeds per shot; draws stay below 3,000,000


def parse(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    add_teacher_args(p)
    p.add_argument("--shots", type=int, nargs="+", default=[5, 10, 20], help="adaptation trajectories (several allowed; 0: the pre-trained agent, not adapted)")
    p.add_argument("--settings", nargs="+", default=list(RQ2_SETTINGS), help="pre-training language settings")
    p.add_argument("--adapt-setting", default="pool_hf", help="language of the adaptation data (paper: pool_hf)")
    p.add_argument("--adapt-draw", type=int, default=0, metavar="K",
                   help=f"which draw of the unseen task's trajectories to adapt on, 0-{MAX_DRAW} (every run adapts "
                        f"on the same draw; draw K starts at seed {ADAPT_SEED_OFFSET:,} + {DRAW_STRIDE:,} K)")
    args = p.parse_args(argv)
    check_common(args)
    check_shots(args.shots)
    if not 0 <= args.adapt_draw <= MAX_DRAW:
        raise UsageError(f"--adapt-draw must be in 0-{MAX_DRAW}, got {args.adapt_draw}")
    from envs.pools import SETTINGS

    bad = [s for s in args.settings + [args.adapt_setting] if s not in SETTINGS]
    if bad:
        raise UsageError(f"unknown language setting(s) {bad}; choose from {', '.join(SETTINGS)}")
    return args


def check_shots(shots) -> None:
    """--shots of rq2 and aligned: adaptation trajectories, 0 meaning the pre-trained agent."""
    if any(n < 0 for n in shots):
        raise UsageError(f"--shots must be 0 (no adaptation) or more, got {shots}")


def adapted_agents(ctx: RunDirectory, settings, shots, adapt_setting=None):
    """{(setting, n): adapted agent dir}; ``adapt_setting=None`` adapts with each agent's own language."""
    num = ctx.args.trajectories or ctx.sizes.rq2_pretrain_trajectories
    pretrain = ctx.datasets("rq2_pretrain", num, settings)
    offset = ADAPT_SEED_OFFSET + DRAW_STRIDE * getattr(ctx.args, "adapt_draw", 0)  # aligned: draw 0
    out = {}
    for setting in settings:
        base = ctx.agent(f"rq2-pretrain-{setting}", pretrain[setting])
        for n in shots:
            if n == 0:  # the baseline of adaptation: the pre-trained agent on the unseen task
                out[(setting, 0)] = base
                continue
            language = adapt_setting or setting
            adapt = ctx.datasets("rq2_adapt", n, [language], seed_offset=offset)[language]
            out[(setting, n)] = ctx.agent(f"rq2-{setting}-adapt{n}-{language}", adapt, init_from=base, adapt=True)
    return out, num


def run(argv=None) -> dict:
    args = parse(argv)
    ctx = RunDirectory(args, "rq2")
    agents, num = adapted_agents(ctx, args.settings, args.shots, args.adapt_setting)
    results = Results(ctx)
    for (setting, n), agent in agents.items():
        results.add({"setting": setting, "shots": n, "teacher": args.teacher},
                    ctx.evaluation(agent, "rq2_adapt", args.teacher))
    meta = {"env": args.env, "preset": args.preset, "pretrain_trajectories": num, "shots": args.shots,
            "seeds": list(ctx.seeds), "eval_episodes": ctx.eval_episodes, "teacher": args.teacher,
            "adapt_setting": args.adapt_setting, "adapt_draw": args.adapt_draw}
    return results.write(meta, line_figure(results.rows, "shots", "setting", "success", f"RQ2 {args.env}: unseen task",
                                           "adaptation trajectories (shots)"))


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
