"""RQ1: which training language gives the best agent on seen tasks?

Generates (or reuses) one set of trajectories, words it five ways (no language, template H,
template F, template H+F, pool H+F), trains one agent per setting and seed, and evaluates all of
them with the same online teacher on held-out episode seeds.

    python -m experiments.rq1 --env messenger --preset smoke
    python -m experiments.rq1 --env messenger --preset smoke --voice-pool default

``--voice-pool FILE|default`` evaluates every agent a second time with the teacher wording from
that pool (``default``: ``envs/<env>/pool_eval_voice.json``, a different writer's voice) and
reports the robustness fraction of each language setting: its gain in success over the
no-language agent under the new voice, divided by the same gain under the pool's own test split.

``--new-speaker-training`` trains the agents for a speaker nobody on the project wrote: train silence
0.1, the first evaluation voice's sentences in the pool settings' training pool, word noise 0.05
and twice the preset's train steps (evaluate them under ``envs/<env>/pool_eval_stranger.json``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.checked_files import file_digest, write_atomic, write_json
from experiments.command_line import add_teacher_args, base_parser
from experiments.error_exit import UsageError, main_guard
from experiments.figures import bar_figure
from experiments.input_checks import check_common, check_eval_pool_file
from experiments.presets import LABELS, RQ1_SETTINGS
from experiments.results_files import MIN_RUNS_FOR_CI, Results
from experiments.run_directory import RunDirectory

OWN, VOICE = "own split", "new voice"  # the "wording" label of a row under --voice-pool


def parse(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    add_teacher_args(p)
    p.add_argument("--settings", nargs="+", default=list(RQ1_SETTINGS), help="training-language settings to compare")
    p.add_argument("--voice-pool", default=None, metavar="FILE|default",
                   help="also evaluate every agent with feedback worded from this pool's test split (default: "
                        "envs/<env>/pool_eval_voice.json) and report each setting's robustness fraction")
    p.add_argument("--new-speaker-training", action="store_true",
                   help="train for a new speaker: --train-silence 0.1, --train-voice <the pool's first evaluation voice>, "
                        "--word-noise 0.05 and twice the preset's train steps (results/README.md, 'A new speaker')")
    args = p.parse_args(argv)
    if args.new_speaker_training:
        new_speaker_training(args)
    check_common(args)
    from envs.pools import SETTINGS

    bad = [s for s in args.settings if s not in SETTINGS]
    if bad:
        raise UsageError(f"unknown language setting(s) {bad}; choose from {', '.join(SETTINGS)}")
    if args.voice_pool is not None:
        args.voice_pool = voice_pool_path(args)
        check_eval_pool_file(args.voice_pool, args, "--voice-pool")
        if "none" not in args.settings or len(args.settings) < 2:
            raise UsageError("--voice-pool measures gains over the no-language agent: --settings needs none "
                             "and at least one language setting")
    return args


# --new-speaker-training: of the options tried, the one that came closest to keeping 0.9 of pool H+F's gain
# under a deliberately different voice (the stranger) without losing own-split success, with the default
# teacher and at every step; what it keeps and costs: results/README.md, "A new speaker: the target".
NEW_SPEAKER = {"train_silence": 0.1, "word_noise": 0.05, "steps_factor": 2}


def new_speaker_training(args) -> None:
    """Set --new-speaker-training's four training options on ``args``; refuse one given by hand too,
    and an evaluation in the voice it trains on."""
    from envs.registry import KNOWN_ENVS, get_spec
    from envs.voice import default_eval_voice_path
    from experiments.presets import PRESETS, SIZES
    from ltdt_jax.config import PRESETS as MODEL_PRESETS

    given = [flag for flag, on in (("--train-silence", args.train_silence), ("--word-noise", args.word_noise),
                                   ("--train-voice", args.train_voice), ("--train-steps", args.train_steps is not None)) if on]
    if given:
        raise UsageError(f"--new-speaker-training sets {', '.join(given)} itself: leave {'it' if len(given) == 1 else 'them'} "
                         "out, or drop --new-speaker-training and give all four options")
    if args.env not in KNOWN_ENVS or args.preset not in PRESETS:
        return  # check_common names the unknown one
    sizes = SIZES[(args.preset, args.env)]
    steps = sizes.train_steps or MODEL_PRESETS[sizes.model_preset]["train"]["num_steps"]
    voice = default_eval_voice_path(args.pool or get_spec(args.env).pool_path)
    if voice.is_relative_to(Path.cwd()):
        voice = voice.relative_to(Path.cwd())  # as one would type it, into results.json
    if args.voice_pool == "default" or (args.voice_pool and Path(args.voice_pool).resolve() == voice.resolve()):
        raise UsageError(f"--new-speaker-training trains on {voice}, the first evaluation voice: evaluate with another, "
                         f"e.g. --voice-pool {voice.with_name('pool_eval_stranger.json')}")
    args.train_silence, args.word_noise = NEW_SPEAKER["train_silence"], NEW_SPEAKER["word_noise"]
    args.train_voice, args.train_steps = [voice], NEW_SPEAKER["steps_factor"] * steps


def voice_pool_path(args) -> Path:
    if args.voice_pool == "default":
        from envs.registry import get_spec
        from envs.voice import default_eval_voice_path

        return default_eval_voice_path(get_spec(args.env).pool_path)
    return Path(args.voice_pool)


def run(argv=None) -> dict:
    args = parse(argv)
    ctx = RunDirectory(args, "rq1")
    num = args.trajectories or ctx.sizes.rq1_trajectories
    datasets = ctx.datasets("rq1", num, args.settings)
    results = Results(ctx)
    agents, own, voice = {}, {}, {}
    for setting in args.settings:
        agents[setting] = agent = ctx.agent(f"rq1-{setting}", datasets[setting])
        own[setting] = ctx.evaluation(agent, "rq1", args.teacher)
        wording = {"wording": OWN} if args.voice_pool else {}
        results.add({"setting": setting, "teacher": args.teacher, **wording}, own[setting])
    if args.voice_pool:
        for setting in args.settings:
            voice[setting] = ctx.evaluation(agents[setting], "rq1", args.teacher, eval_pool=args.voice_pool)
            results.add({"setting": setting, "teacher": args.teacher, "wording": VOICE}, voice[setting])
    meta = {"env": args.env, "preset": args.preset, "trajectories": num, "seeds": list(ctx.seeds),
            "eval_episodes": ctx.eval_episodes, "teacher": args.teacher}
    label = (lambda r: f"{LABELS[r['setting']]}\n({r['wording']})") if args.voice_pool else "setting"
    out = results.write(meta, bar_figure(results.rows, label, "success",
                                         f"RQ1 {args.env}: seen tasks ({args.teacher} teacher)"))
    if args.voice_pool:
        out["robustness"] = write_robustness(ctx, robustness(own, voice), args.voice_pool)
    return out


# ---------------------------------------------------------------------------------------------
# The robustness measure


def _per_seed_success(evaluation) -> np.ndarray:
    return np.array([a["success"] for a in evaluation["per_agent"]], float)


def _episode_se(evaluation) -> float:
    """Standard error of the success rate over all episodes (the error shown below
    ``MIN_RUNS_FOR_CI`` runs, as the summary table does)."""
    x = np.array([e["success"] for e in evaluation.get("episodes", [])], float)
    return float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def _fraction(gain_voice: float, gain_own: float) -> float | None:
    """gain under the new voice / gain under the own split; None ("undefined") when the own
    gain is not positive (no gain to keep)."""
    return float(gain_voice / gain_own) if gain_own > 0 else None


def robustness(own: dict, voice: dict) -> dict:
    """Per setting: success (mean, ci95, per seed) under the own test split and the new voice,
    and for each language setting the gains over ``none`` (per seed, paired by seed index) and
    the robustness fraction, from the mean gains and per seed (None where undefined), with the
    mean ± ci95 of the per-seed fractions when every seed's is defined and there are at least
    ``MIN_RUNS_FOR_CI`` seeds."""
    from ltdt_jax.evaluate import summarise

    base_own, base_voice = _per_seed_success(own["none"]), _per_seed_success(voice["none"])
    out = {}
    for setting in own:
        s_own, s_voice = _per_seed_success(own[setting]), _per_seed_success(voice[setting])
        entry = {"success_own": summarise(s_own), "success_voice": summarise(s_voice),
                 "success_own_per_seed": s_own.tolist(), "success_voice_per_seed": s_voice.tolist(),
                 "success_own_episode_se": _episode_se(own[setting]),
                 "success_voice_episode_se": _episode_se(voice[setting])}
        if setting != "none":
            g_own, g_voice = s_own - base_own, s_voice - base_voice
            per_seed = [_fraction(v, o) for v, o in zip(g_voice, g_own)]
            entry.update(gain_own=summarise(g_own), gain_voice=summarise(g_voice),
                         gain_own_per_seed=g_own.tolist(), gain_voice_per_seed=g_voice.tolist(),
                         fraction=_fraction(float(g_voice.mean()), float(g_own.mean())),
                         fraction_per_seed=per_seed, fraction_seed_mean=None, fraction_seed_ci95=None)
            if all(f is not None for f in per_seed) and len(per_seed) >= MIN_RUNS_FOR_CI:
                s = summarise(per_seed)
                entry.update(fraction_seed_mean=s["mean"], fraction_seed_ci95=s["ci95"])
        out[setting] = entry
    return out


def _num(x: float | None, ci: float | None = None) -> str:
    if x is None:
        return "undefined"
    return f"{x:.3f}" + (f" ± {ci:.3f}" if ci is not None and np.isfinite(ci) else "")


def robustness_markdown(measure: dict, voice_pool: Path) -> str:
    lines = [f"## Robustness to a new voice ({voice_pool})", "",
             "| setting | success, own test split | success, new voice | gain over none, own | "
             "gain over none, new voice | robustness fraction | per seed | seed mean ± CI |",
             "|---|---|---|---|---|---|---|---|"]
    few_runs = min(e["success_own"]["n"] for e in measure.values()) < MIN_RUNS_FOR_CI

    def success(e, wording):
        return _num(e[f"success_{wording}"]["mean"],
                    e[f"success_{wording}_episode_se"] if few_runs else e[f"success_{wording}"]["ci95"])

    for setting, e in measure.items():
        cells = [setting, success(e, "own"), success(e, "voice")]
        if setting == "none":
            cells += ["", "", "", "", ""]
        else:
            cells += [_num(e["gain_own"]["mean"], None if few_runs else e["gain_own"]["ci95"]),
                      _num(e["gain_voice"]["mean"], None if few_runs else e["gain_voice"]["ci95"]),
                      _num(e["fraction"]),
                      ", ".join(_num(f) for f in e["fraction_per_seed"]),
                      _num(e["fraction_seed_mean"], e["fraction_seed_ci95"]) if e["fraction_seed_mean"] is not None
                      else "n/a"]
        lines.append("| " + " | ".join(cells) + " |")
    spread = ("± is the standard error of the success over all episodes (fewer than "
              f"{MIN_RUNS_FOR_CI} runs)" if few_runs else "± is the 95% confidence half-width over runs")
    lines += ["", f"Mean over runs (seeds); {spread}. Robustness fraction = (success(setting) - success(none)) under "
              "the new voice / the same gain under the own test split, from the mean gains over seeds; undefined "
              "where the own-split gain is not positive. The seed mean ± 95% CI needs every seed's fraction defined "
              f"and at least {MIN_RUNS_FOR_CI} seeds.", ""]
    return "\n".join(lines)


def write_robustness(ctx: RunDirectory, measure: dict, voice_pool: Path) -> dict:
    """The measure into results.json (``robustness``, ``voice_pool``), summary.md and stdout."""
    import json

    results_path = ctx.run_dir / "results.json"
    results = json.loads(results_path.read_text())
    results.update(voice_pool=str(voice_pool), voice_pool_digest=file_digest(voice_pool), robustness=measure)
    write_json(results_path, results)
    text = robustness_markdown(measure, voice_pool)
    summary = ctx.run_dir / "summary.md"
    write_atomic(summary, summary.read_text() + "\n" + text)
    print(text)
    return measure


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
