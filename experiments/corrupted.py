"""Performance under corrupted language: the pool-H+F agent evaluated with empty feedback and
with disturbed feedback (wrong content, praise and criticism flipped) at every step, against the
no-language agent. ``--disturb-mode`` picks the disturbance rule where the environment has several
(ALFWorld: mixed, flip, wrong_action).

    python -m experiments.corrupted --env messenger
    python -m experiments.corrupted --env alfworld --disturb-mode wrong_action
"""
from __future__ import annotations

from experiments.command_line import add_disturb_mode_arg, base_parser
from experiments.error_exit import main_guard
from experiments.figures import bar_figure
from experiments.input_checks import check_common
from experiments.results_files import Results
from experiments.run_directory import RunDirectory


def parse(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    add_disturb_mode_arg(p)
    args = p.parse_args(argv)
    check_common(args)
    return args


def run(argv=None) -> dict:
    args = parse(argv)
    ctx = RunDirectory(args, "corrupted")
    num = args.trajectories or ctx.sizes.rq1_trajectories
    datasets = ctx.datasets("rq1", num, ["none", "pool_hf"])
    baseline = ctx.agent("rq1-none", datasets["none"])
    agent = ctx.agent("rq1-pool_hf", datasets["pool_hf"])
    results = Results(ctx)
    for name, agent_dir, teacher in (("No Language / empty", baseline, "empty"),
                                     ("Pool H+F / empty", agent, "empty"),
                                     ("Pool H+F / disturbed", agent, "disturbed")):
        results.add({"condition": name, "teacher": teacher}, ctx.evaluation(agent_dir, "rq1", teacher))
    meta = {"env": args.env, "preset": args.preset, "trajectories": num, "seeds": list(ctx.seeds),
            "eval_episodes": ctx.eval_episodes, "disturb_mode": args.disturb_mode}
    return results.write(meta, bar_figure(results.rows, "condition", "success",
                                          f"{args.env}: empty and disturbed feedback"
                                          + (f" ({args.disturb_mode})" if args.disturb_mode else "")))


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
