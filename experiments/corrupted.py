"""Performance under corrupted language: the pool-H+F agent evaluated with empty feedback and
with disturbed feedback (wrong content, praise and criticism flipped) at every step, against the
no-language agent.

    python -m experiments.corrupted --env messenger
"""
from __future__ import annotations

from experiments.common import (Context, bar_figure, base_parser, check_common, episode_rows, main_guard,
                                summary_row, write_results)


def parse(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    args = p.parse_args(argv)
    check_common(args)
    return args


def run(argv=None) -> dict:
    args = parse(argv)
    ctx = Context(args, "corrupted")
    num = args.trajectories or ctx.sizes.rq1_trajectories
    datasets = ctx.datasets("rq1", num, ["none", "pool_hf"])
    baseline = ctx.agent("rq1-none", datasets["none"])
    agent = ctx.agent("rq1-pool_hf", datasets["pool_hf"])
    rows, episodes = [], []
    for name, agent_dir, teacher in (("No Language / empty", baseline, "empty"),
                                     ("Pool H+F / empty", agent, "empty"),
                                     ("Pool H+F / disturbed", agent, "disturbed")):
        evaluation = ctx.evaluation(agent_dir, "rq1", teacher)
        label = {"condition": name, "teacher": teacher}
        rows.append(summary_row(label, evaluation))
        episodes += episode_rows(label, evaluation)
    meta = {"env": args.env, "preset": args.preset, "trajectories": num, "seeds": list(ctx.seeds),
            "eval_episodes": ctx.eval_episodes}
    write_results(ctx.run_dir, "corrupted", rows, episodes, meta,
                  bar_figure(rows, "condition", "return", f"{args.env}: empty and disturbed feedback"))
    print((ctx.run_dir / "summary.md").read_text())
    return {"run_dir": ctx.run_dir, "rows": rows}


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
