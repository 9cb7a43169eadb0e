"""Performance against feedback frequency: the pool-H+F agent evaluated with pool H+F feedback
given with probability p at each step (silence otherwise), for p in 0, 0.2, ..., 1.0.

    python -m experiments.frequency --env messenger
"""
from __future__ import annotations

from experiments.command_line import base_parser
from experiments.error_exit import UsageError, main_guard
from experiments.figures import line_figure
from experiments.input_checks import check_common
from experiments.results_files import Results
from experiments.run_directory import RunDirectory


def parse(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--probabilities", type=float, nargs="+", default=[0.0, 0.2, 0.4, 0.6, 0.8, 1.0],
                   help="feedback probabilities p")
    p.add_argument("--setting", default="pool_hf", help="training language of the agent")
    args = p.parse_args(argv)
    check_common(args)
    if any(not 0 <= q <= 1 for q in args.probabilities):
        raise UsageError(f"--probabilities must lie in [0, 1], got {args.probabilities}")
    return args


def run(argv=None) -> dict:
    args = parse(argv)
    ctx = RunDirectory(args, "frequency")
    num = args.trajectories or ctx.sizes.rq1_trajectories
    agent = ctx.agent(f"rq1-{args.setting}", ctx.datasets("rq1", num, [args.setting])[args.setting])
    results = Results(ctx)
    for q in args.probabilities:
        results.add({"setting": args.setting, "p": q}, ctx.evaluation(agent, "rq1", "frequency", {"p": q}))
    meta = {"env": args.env, "preset": args.preset, "trajectories": num, "seeds": list(ctx.seeds),
            "eval_episodes": ctx.eval_episodes}
    return results.write(meta, line_figure(results.rows, "p", None, "success", f"{args.env}: feedback frequency",
                                           "probability of feedback at each step"))


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
