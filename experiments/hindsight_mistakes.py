"""Does hindsight help an agent correct a mistake? The paper's appendix study, on HomeGrid.

A no-language agent and a template-hindsight agent are trained on the RQ1 data (settings ``none``
and ``template_h``). For each of R runs per mistake type (navigation, pick/drop, bin), the expert
drives an evaluation episode to a state where that mistake applies (a step drawn uniformly among
those where it does), the mistake is made (the opposite move; drop for pick up and back; a wrong
one of pedal/grasp/lift), and both agents get the same history as context: the expert's steps,
then the mistake, then the state after it. The template-H agent's language is the template
hindsight of each step (at the last step, the comment on the mistake); the no-language agent's
is "". An agent scores when its next action equals the expert's correct action there.

    python -m experiments.hindsight_mistakes --preset smoke

Results: % correct per mistake type and agent, mean over the training seeds; the ± in summary.md
is the standard deviation over seeds; results.csv also has the 95% confidence half-width over
seeds and the binomial standard error of the pooled proportion.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from envs.registry import KNOWN_ENVS
from experiments.checked_files import digest, read_checked_json, write_atomic, write_checked_json, write_json
from experiments.command_line import base_parser
from experiments.error_exit import UsageError, main_guard
from experiments.input_checks import check_common
from experiments.presets import EVAL_SEED_OFFSET, LABELS
from experiments.results_files import csv_text
from experiments.run_directory import RunDirectory

SETTINGS = ("none", "template_h")
MISTAKES = ("navigation", "pick_drop", "bin")  # envs.homegrid.perturbed.MISTAKE_KINDS
MISTAKE_LABELS = {"navigation": "Navigation", "pick_drop": "Object Pick/Drop", "bin": "Bin manipulation"}
RUNS = {"smoke": 20, "medium": 100, "paper": 500}
HISTORY = ("aligned", "mistake_only")
# Paper appendix table (% correct next action, 500 runs): (No Lang, Template Hindsight), mean ± spread.
PAPER = {"navigation": ((37.6, 0.3), (46.2, 0.2)), "pick_drop": ((37.4, 2.5), (41.8, 1.6)),
         "bin": ((23.5, 1.2), (24.8, 0.9))}
POLICY_CHUNK = 128  # probes per policy call: one compiled shape, bounded memory


def parse(argv=None):
    p = base_parser(__doc__.splitlines()[0], envs=("homegrid",), default_env="homegrid")
    p.add_argument("--runs", type=int, default=None,
                   help=f"runs (mistake probes) per mistake type; default {RUNS['smoke']} at smoke, "
                        f"{RUNS['paper']} at paper (the paper's 500)")
    p.add_argument("--mistakes", nargs="+", default=list(MISTAKES), help=f"mistake types, of: {', '.join(MISTAKES)}")
    p.add_argument("--history", default="aligned", choices=HISTORY,
                   help="template-H agent's language before the mistake: aligned (the template hindsight of "
                        "every step, as in training) or mistake_only (silence until the comment on the mistake)")
    p.add_argument("--probe-seed", type=int, default=EVAL_SEED_OFFSET,
                   help="first episode seed tried for probes (training data uses seeds from 0)")
    args = p.parse_args(argv)
    if args.env != "homegrid":
        why = ("the navigation, pick/drop and bin mistakes of this study exist only in HomeGrid (the paper's "
               "appendix runs it there alone)")
        if args.env in KNOWN_ENVS:
            raise UsageError(f"hindsight_mistakes does not run on {args.env!r}: {why}; use --env homegrid")
        raise UsageError(f"unknown environment {args.env!r}; hindsight_mistakes runs on homegrid only: {why}")
    check_common(args, envs=("homegrid",))
    bad = [m for m in args.mistakes if m not in MISTAKES]
    if bad:
        raise UsageError(f"unknown mistake type(s) {bad}; choose from {', '.join(MISTAKES)}")
    if args.runs is not None and args.runs < 1:
        raise UsageError(f"--runs must be at least 1, got {args.runs}")
    args.mistakes = list(dict.fromkeys(args.mistakes))
    return args


# ---------------------------------------------------------------------------------------------
# Probes: a state reached by the expert, a mistake made there, and the history that led to it


@dataclasses.dataclass
class Probe:
    """One run: episode ``seed``, ``n`` expert steps, then ``mistake_action``; the ground truth
    is ``expert_action``, the expert's action at the state after the mistake. ``states`` /
    ``rewards`` / ``infos`` are the replayed history: states[t] and infos[t] are what step t
    showed (t = 0 after reset, t = n + 1 after the mistake), rewards[t] what action t earned."""

    mistake: str
    seed: int
    n: int
    actions: list[int]  # the expert's n actions, then the mistake
    mistake_action: int
    expert_action: int
    states: list[np.ndarray]
    rewards: list[float]
    infos: list[dict]

    @property
    def hindsight_key(self) -> str:
        return self.infos[-1]["hindsight"].key


def draw_probes(spec, mistakes: Sequence[str], runs: int, first_seed: int, env_kwargs) -> list[Probe]:
    """``runs`` probes per mistake type from consecutive episode seeds; a seed where the mistake
    never applies (e.g. no closed bin on the expert's way) is passed over."""
    from envs.homegrid.perturbed import inject_mistake, mistake_steps

    probes = []
    for kind in mistakes:
        found, seed = 0, first_seed
        while found < runs:
            if seed - first_seed > 100 * runs + 1000:
                raise RuntimeError(f"only {found} of {runs} {kind} probes in {seed - first_seed} episode seeds "
                                   f"from {first_seed}; that mistake is too rare in these tasks {dict(env_kwargs)}")
            steps = mistake_steps(seed, kind, **env_kwargs)
            if steps:
                rng = np.random.default_rng([seed, MISTAKES.index(kind), 7919])
                n = int(steps[int(rng.integers(len(steps)))])
                probe = inject_mistake(seed, n, kind, rng=rng, **env_kwargs)
                # A mistake that ends the episode (the task done by chance, or the step cap) has
                # no next action to score.
                if probe.expert_action is not None:
                    probes.append(_replay(spec, probe, n, env_kwargs))
                    found += 1
            seed += 1
    return probes


def _replay(spec, probe, n: int, env_kwargs) -> Probe:
    """Replay a probe's actions from reset, keeping what every step showed (for the context)."""
    env = spec.make_env(**dict(env_kwargs, expert_length=False))
    obs, info = env.reset(seed=probe.seed)
    states, rewards, infos = [obs], [], [info]
    for action in probe.prefix:
        obs, reward, terminated, truncated, info = env.step(action)
        states.append(obs)
        rewards.append(float(reward))
        infos.append(info)
    if not np.array_equal(obs, probe.obs) or info["expert_action"] != probe.expert_action:
        raise RuntimeError(f"replaying seed {probe.seed} did not reach the probe's state; the environment "
                           "is not deterministic given its seed and actions")
    return Probe(probe.mistake, probe.seed, n, list(probe.prefix), int(probe.mistake_action),
                 int(probe.expert_action), states, rewards, infos)


def probe_contexts(probes: Sequence[Probe], spec, encoder, teacher, context_len: int, target_return: float,
                   return_scale: float, combine: str, history: str) -> tuple[dict[str, np.ndarray], list[str]]:
    """The policy's input at each probe's scoring step, [E, K, ...], built as the evaluator
    builds it (``ContextBuffer``), with the teacher speaking after every step; and the words of
    each probe's scoring step (the comment on the mistake)."""
    from ltdt_jax.evaluate import ContextBuffer

    silence = ("", "")
    per_probe, last_words = [], []
    for probe in probes:
        buffer = ContextBuffer.for_spec(spec, 1, context_len, probe.states[0], encoder.dim)
        teacher.reset(1, probe.seed)
        rtg = target_return / return_scale
        last_step = len(probe.states) - 1
        for t, (state, info) in enumerate(zip(probe.states, probe.infos)):
            last = None if t == 0 else [np.asarray([probe.actions[t - 1]])]
            (parts,) = teacher([info], last, np.ones(1, bool))
            if history == "mistake_only" and t < last_step:
                parts = silence
            buffer.push(np.asarray(state)[None], np.float32(rtg), encoder.encode_parts([parts], combine), t)
            if t < last_step:
                buffer.record_actions(np.asarray([[probe.actions[t]]]))
                rtg -= probe.rewards[t] / return_scale
        last_words.append(" ".join(p for p in parts if p))
        context = buffer.context(encoder.encode([probe.infos[0]["task"]]))
        per_probe.append({k: v[0] for k, v in context.items()})  # drop the agent axis: [1, ...]
    return {k: np.concatenate([c[k] for c in per_probe]) for k in per_probe[0]}, last_words


def next_actions(policy, contexts: dict[str, np.ndarray], chunk: int = POLICY_CHUNK) -> np.ndarray:
    """Every agent's next action at every probe: [S, E] (one policy call per chunk of probes)."""
    S, E = policy.num_agents, len(contexts["mask"])
    out = np.zeros((S, E), np.int64)
    for start in range(0, E, chunk):
        idx = np.arange(start, min(start + chunk, E))
        padded = np.concatenate([idx, np.full(chunk - len(idx), idx[-1])])  # one shape: compile once
        ctx = {k: np.broadcast_to(v[padded][None], (S, *v[padded].shape)) for k, v in contexts.items()}
        actions = np.asarray(policy(ctx, [{}] * (S * chunk))).reshape(S, chunk, -1)[..., 0]
        out[:, idx] = actions[:, : len(idx)]
    return out


# ---------------------------------------------------------------------------------------------
# The study


def score_agent(ctx: RunDirectory, agent_dir: Path, setting: str, probes: Sequence[Probe], probe_key: str) -> dict:
    """Each seed's next action at each probe, cached in the run's eval/ folder."""
    from ltdt_jax.agent import load_agent
    from ltdt_jax.evaluate import ModelPolicy

    key = digest({"agent": agent_dir.name, "probes": probe_key, "history": ctx.args.history,
                  "encoder": ctx.args.encoder, "combine": ctx.args.combine})
    out = ctx.run_dir / "eval" / f"{agent_dir.name}--mistakes-{key}.json"
    cached = read_checked_json(out, ctx.log)
    if cached is not None:
        return cached
    model_cfg, train_cfg, params, stats, _ = load_agent(agent_dir / "checkpoints")
    teacher = ctx.teacher("aligned", setting=setting)  # the agent's own training language, test wording
    contexts, last_words = probe_contexts(probes, ctx.spec, ctx.encoder, teacher, model_cfg.context_len,
                                          train_cfg.target_return, train_cfg.return_scale, ctx.args.combine,
                                          ctx.args.history)
    actions = next_actions(ModelPolicy(model_cfg, params, stats), contexts)
    result = {"agent": agent_dir.name, "setting": setting, "actions": actions.tolist(),
              "language_after_mistake": last_words}
    write_checked_json(out, result)
    return result


def summarise_correct(correct: np.ndarray) -> dict:
    """% correct from a [S, R] boolean array: mean, std and 95% CI over the S seeds, and the
    binomial standard error of the pooled proportion over S * R answers."""
    from ltdt_jax.evaluate import summarise

    per_seed = 100.0 * correct.mean(axis=1)
    s = summarise(per_seed)
    p = float(correct.mean())
    return {"correct_mean": s["mean"], "correct_std": s["std"], "correct_ci95": s["ci95"],
            "correct_binomial_se": 100.0 * math.sqrt(p * (1 - p) / correct.size),
            "per_seed": per_seed.tolist()}


def run(argv=None) -> dict:
    args = parse(argv)
    ctx = RunDirectory(args, "hindsight_mistakes")
    runs = args.runs or RUNS[args.preset]
    num = args.trajectories or ctx.sizes.rq1_trajectories
    env_kwargs = dict(ctx.spec.tasks["rq1"].env_kwargs)
    ctx.log(f"drawing {runs} probes per mistake type ({', '.join(args.mistakes)}) from seed {args.probe_seed}")
    probes = draw_probes(ctx.spec, args.mistakes, runs, args.probe_seed, env_kwargs)
    probe_key = digest({"mistakes": args.mistakes, "runs": runs, "first_seed": args.probe_seed,
                        "env_kwargs": env_kwargs, "probes": [(p.seed, p.n, p.mistake_action) for p in probes]})
    datasets = ctx.datasets("rq1", num, SETTINGS)
    scores = {}
    for setting in SETTINGS:
        agent_dir = ctx.agent(f"rq1-{setting}", datasets[setting])
        with ctx.times("evaluation"):
            scores[setting] = score_agent(ctx, agent_dir, setting, probes, probe_key)

    expert = np.array([p.expert_action for p in probes])
    kinds = np.array([p.mistake for p in probes])
    rows, episodes = [], []
    for kind in args.mistakes:
        for setting in SETTINGS:
            actions = np.asarray(scores[setting]["actions"])  # [S, E]
            correct = actions[:, kinds == kind] == expert[kinds == kind]
            paper = PAPER[kind][SETTINGS.index(setting)]
            rows.append({"mistake": kind, "agent": setting, **summarise_correct(correct), "runs": len(ctx.seeds),
                         "probes": int(correct.shape[1]), "paper_mean": paper[0], "paper_pm": paper[1]})
        for s, train_seed in enumerate(ctx.seeds):
            for e in np.flatnonzero(kinds == kind):
                p = probes[e]
                for setting in SETTINGS:
                    a = int(scores[setting]["actions"][s][e])
                    episodes.append({"mistake": kind, "agent": setting, "train_seed": train_seed,
                                     "episode_seed": p.seed, "expert_steps": p.n, "mistake_action": p.mistake_action,
                                     "expert_action": p.expert_action, "agent_action": a,
                                     "correct": int(a == p.expert_action), "hindsight_key": p.hindsight_key,
                                     "language": scores[setting]["language_after_mistake"][e]})
    hindsight_keys = {kind: _counts([p.hindsight_key for p in probes if p.mistake == kind]) for kind in args.mistakes}
    meta = {"env": args.env, "preset": args.preset, "trajectories": num, "seeds": list(ctx.seeds),
            "runs_per_mistake": runs, "history": args.history, "probe_seed": args.probe_seed,
            "hindsight_after_mistake": hindsight_keys,
            "plus_minus": "standard deviation over training seeds (summary.md); ci95 over seeds and the "
                          "binomial standard error of the pooled proportion are in results.csv",
            **ctx.protocol(), "timings_s": ctx.times.report()}
    write_outputs(ctx.run_dir, rows, episodes, meta)
    print((ctx.run_dir / "summary.md").read_text())
    return {"run_dir": ctx.run_dir, "rows": rows, "probes": probes}


def _counts(items) -> dict[str, int]:
    keys, counts = np.unique(items, return_counts=True)
    return {str(k): int(c) for k, c in zip(keys, counts)}


# ---------------------------------------------------------------------------------------------
# Results files (the study's metric is % correct, not the return columns of results_files.write_results)


def write_outputs(run_dir: Path, rows: list[dict], episodes: list[dict], meta: dict) -> None:
    flat = [{k: v for k, v in r.items() if k != "per_seed"} for r in rows]
    write_json(run_dir / "results.json", {"command": "hindsight_mistakes", **meta, "rows": rows, "episodes": episodes})
    write_atomic(run_dir / "results.csv", csv_text(flat))
    write_atomic(run_dir / "episodes.csv", csv_text(episodes))
    write_atomic(run_dir / "summary.md", summary_markdown(rows, meta))
    tmp = run_dir / ".figure.tmp.png"
    draw_figure(rows, meta, tmp)
    tmp.replace(run_dir / "figure.png")


def summary_markdown(rows: list[dict], meta: dict) -> str:
    by = {(r["mistake"], r["agent"]): r for r in rows}
    kinds = list(dict.fromkeys(r["mistake"] for r in rows))
    lines = [f"# hindsight_mistakes: {meta['env']} ({meta['preset']})", "",
             f"{meta['runs_per_mistake']} runs per mistake type, {len(meta['seeds'])} training seeds "
             f"{meta['seeds']}, {meta['trajectories']} training trajectories, history={meta['history']}.", "",
             "| mistake type | No Lang (%) | Template Hindsight (%) | probes | paper No Lang | paper Template H |",
             "|---|---|---|---|---|---|"]
    for kind in kinds:
        cells = [f"{by[(kind, s)]['correct_mean']:.1f} ± {by[(kind, s)]['correct_std']:.1f}" for s in SETTINGS]
        paper = [f"{m:.1f} ± {pm:.1f}" for m, pm in PAPER[kind]]
        lines.append(f"| {MISTAKE_LABELS[kind]} | {cells[0]} | {cells[1]} | {by[(kind, SETTINGS[0])]['probes']} | "
                     f"{paper[0]} | {paper[1]} |")
    lines += ["", "% of runs where the agent's next action after the mistake equals the expert's. Mean over "
              "training seeds; ± is the standard deviation over seeds (results.csv adds the 95% CI over seeds "
              "and the binomial standard error). The paper does not say what its ± is."]
    return "\n".join(lines) + "\n"


def draw_figure(rows: list[dict], meta: dict, path: Path) -> None:
    """Grouped bars per mistake type (no language vs template hindsight), std error bars, and the
    paper's values as markers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = list(dict.fromkeys(r["mistake"] for r in rows))
    by = {(r["mistake"], r["agent"]): r for r in rows}
    x = np.arange(len(kinds))
    width = 0.38
    fig, ax = plt.subplots(figsize=(2.0 * len(kinds) + 2, 3.6))
    for i, setting in enumerate(SETTINGS):
        offset = (i - 0.5) * width
        means = [by[(k, setting)]["correct_mean"] for k in kinds]
        errs = [by[(k, setting)]["correct_std"] for k in kinds]
        ax.bar(x + offset, means, width, yerr=errs, capsize=4, label=LABELS[setting], color=f"C{i}")
        ax.scatter(x + offset, [PAPER[k][i][0] for k in kinds], marker="D", color="black", s=18, zorder=3,
                   label="paper" if i == 0 else None)
    ax.set_xticks(x, [MISTAKE_LABELS[k] for k in kinds])
    ax.set_ylabel("correct next action (%)")
    ax.set_title(f"Hindsight after a mistake ({meta['env']}, {meta['runs_per_mistake']} runs per type)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=120)
    plt.close(fig)


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
