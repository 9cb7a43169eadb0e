"""Performance against feedback frequency: the pool-H+F agent evaluated with pool H+F feedback
given with probability p at each step (silence otherwise), for p in 0, 0.2, ..., 1.0.

    python -m experiments.frequency --env messenger
"""
from __future__ import annotations

from experiments.common import (Context, UsageError, base_parser, check_common, episode_rows, line_figure,
                                main_guard, summary_row, write_results)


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
    ctx = Context(args, "frequency")
    num = args.trajectories or ctx.sizes.rq1_trajectories
    agent = ctx.agent(f"rq1-{args.setting}", ctx.datasets("rq1", num, [args.setting])[args.setting])
    rows, episodes = [], []
    for q in args.probabilities:
        evaluation = ctx.evaluation(agent, "rq1", "frequency", {"p": q})
        label = {"setting": args.setting, "p": q}
        rows.append(summary_row(label, evaluation))
        episodes += episode_rows(label, evaluation)
    meta = {"env": args.env, "preset": args.preset, "trajectories": num, "seeds": list(ctx.seeds),
            "eval_episodes": ctx.eval_episodes}
    write_results(ctx.run_dir, "frequency", rows, episodes, meta, line_figure(
        rows, "p", None, "return", f"{args.env}: feedback frequency", "probability of feedback at each step"))
    print((ctx.run_dir / "summary.md").read_text())
    return {"run_dir": ctx.run_dir, "rows": rows}


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
