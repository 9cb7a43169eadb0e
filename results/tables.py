"""Print the result tables from the committed result folders under results/.

    python results/tables.py            # every table
    python results/tables.py rq1 claims # some of them, by name (TABLES below)
    python results/tables.py --update   # refill the tables in results/README.md and README.md

Each folder holds a command's results.json (rows with success_mean / success_ci95 over runs) and
command.txt (the command line, wall time and peak RSS that results/sweep.sh recorded).
"""
from __future__ import annotations

import functools
import json
import re
import sys
from pathlib import Path

from experiments.presets import SIZES

HERE = Path(__file__).parent
ORDER = {"rq1": ("none", "template_h", "template_f", "template_hf", "pool_hf"), "rq2": ("none", "pool_h", "pool_f", "pool_hf")}
LABELS = {"none": "no language", "template_h": "template H", "template_f": "template F",
          "template_hf": "template H+F", "pool_hf": "pool H+F", "pool_h": "pool H", "pool_f": "pool F"}


def load(name: str):
    """(results.json, what command.txt says) of the folder ``name``, read once per process."""
    return _load(HERE / name)


@functools.lru_cache(maxsize=None)
def _load(folder: Path):
    results = json.loads((folder / "results.json").read_text())
    lines = (folder / "command.txt").read_text().splitlines()
    # "total wall" (where a run was resumed after a kill) is the sum of its parts
    total = [l.removeprefix("total wall ") for l in lines if l.startswith("total wall ")]
    wall = total[0] if total else lines[1].removeprefix("wall ")
    # sweep.sh divides /usr/bin/time's maximum RSS (KiB) by 1,048,576: GiB, whatever the file says
    rss = re.sub(r" GB\b", " GiB", lines[2].removeprefix("peak RSS "))
    steps = re.search(r"--train-steps (\d+)", lines[0])
    if steps and "train_steps" not in results:  # results.json records it since 2026-12-24; before, the command line
        results["train_steps"] = int(steps.group(1))
    return results, {"command": lines[0], "wall": wall, "rss": rss}


def where(*names: str) -> str:
    """The folder column: the result folders a row was read from."""
    return ", ".join(f"`{name}/`" for name in names)


def cell(row: dict, metric: str = "success") -> str:
    return f"{row[f'{metric}_mean']:.2f} ± {row[f'{metric}_ci95']:.2f}"


def minutes(wall: str) -> str:
    seconds = int(wall.split()[0])
    return f"{seconds // 60} min {seconds % 60:02d} s"


def variant(results: dict, command: str = "") -> str:
    """", pad silence" and/or ", states not normalised" where a run used the official code's
    option (``--pad-language silence``, ``--state-norm none``, ``--part-drop P``), ", adapt lr X"
    under ``--adapt-lr``, ", N trajectories" where its command set ``--trajectories``; "" for the
    defaults."""
    return "".join((f", {results['trajectories']:,} trajectories" if "--trajectories" in command.split() else "",
                    ", pad silence" if results.get("pad_language", "masked") != "masked" else "",
                    ", states not normalised" if results.get("state_norm", "data") != "data" else "",
                    f", H+F part drop {results['part_drop']:g}" if results.get("part_drop") else "",
                    f", adapt lr {results['adapt_lr']:g}" if results.get("adapt_lr") is not None else ""))


def env_label(results: dict) -> str:
    """The environment, with " (S x E)" where the run used fewer than the paper's 5 seeds x 100
    episodes (tables without a runs x episodes column)."""
    return results["env"] + ("" if at_protocol(results) else f" ({size(results)})")


def rq1_table() -> list[str]:
    out = ["| environment | train silence | runs x episodes | " + " | ".join(LABELS[s] for s in ORDER["rq1"])
           + " | wall, peak RSS | folder |", "|---" * (len(ORDER["rq1"]) + 5) + "|"]
    seen = set()
    for folder in sorted(HERE.glob("rq1-*/results.json")):
        results, info = load(folder.parent.name)
        # under --voice-pool each setting has a row per wording: this table is the own test split's
        rows = {r["setting"]: r for r in results["rows"] if r.get("wording", "own split") == "own split"}
        if set(rows) != set(ORDER["rq1"]) and any("wording" in r for r in results["rows"]):
            continue  # a new-voice run of some settings only: the voice table has it
        first = next(iter(rows.values()))
        runs = f"{first['runs']} x {first['episodes_per_run']}"
        best = max(rows.values(), key=lambda r: r["success_mean"])["setting"]
        cells = [("" if s not in rows else f"**{cell(rows[s])}**" if s == best else cell(rows[s])) for s in ORDER["rq1"]]
        options = training_options(results)
        row = (f"| {results['env']}{variant(results, info['command'])}{f', {options}' if options else ''} "
               f"| {results.get('train_silence', 0)} | {runs} | " + " | ".join(cells))
        if row in seen:  # a later command that reused this run's agents and evaluations (e.g. its --voice-pool rerun)
            continue
        seen.add(row)
        out.append(row + f" | {minutes(info['wall'])}, {info['rss']} | {where(folder.parent.name)} |")
    return out


def training_options(results: dict) -> str:
    """The training options a run used beside the paper's setting (the new-voice options, a
    --train-steps override), as its command line names them ("" if none)."""
    return ", ".join(name for name, on in (
        (f"--word-noise {results.get('word_noise')}", results.get("word_noise")),
        ("--mix-parts", results.get("mix_parts")), ("--pool-styles", results.get("pool_styles")),
        ("--train-voice " + " ".join(Path(v).name for v in results.get("train_voices") or []), results.get("train_voices")),
        (steps_option(results), results.get("train_steps"))) if on)


def steps_option(results: dict) -> str:
    """A --train-steps override as a multiple of the preset's steps for that environment ("train
    steps x2"), so that one option reads the same in every environment."""
    steps, sizes = results.get("train_steps"), SIZES.get((results.get("preset"), results.get("env")))
    if not steps:
        return ""
    return f"train steps x{steps / sizes.train_steps:.3g}" if sizes and sizes.train_steps else f"--train-steps {steps}"


VOICE_FILES = {"pool_eval_voice.json": "first voice", "pool_eval_stranger.json": "stranger"}


def robustness_runs():
    """(folder, results, robustness, voice, teacher) of every rq1 or voice-* folder run with
    --voice-pool: the voice by its file ("first voice", "stranger"), the teacher as "default" or
    "p = P" (the frequency teacher)."""
    for folder in sorted(HERE.glob("rq1-*/results.json")) + sorted(HERE.glob("voice-*/results.json")):
        results, info = load(folder.parent.name)
        rob = results.get("robustness")
        if not (rob and "pool_hf" in rob):
            continue
        name = Path(results["voice_pool"]).name
        teacher = results.get("teacher", "simulated-human")
        teacher = {"simulated-human": "default"}.get(teacher, teacher)
        if teacher == "frequency":
            teacher = f"p = {float(flag(info['command'], '--teacher-p')):g}"
        yield folder.parent.name, results, rob, VOICE_FILES.get(name, name), teacher


def training_label(results: dict) -> str:
    """The training (and evaluation) options for a new voice a run used, or the paper's default."""
    snap = f"--eval-snap {results['eval_snap']}" if results.get("eval_snap") else ""
    return ", ".join(filter(None, (training_options(results), snap))) or "paper default (clean sentences)"


def voice_runs():
    """(folder, results, robustness) of every rq1 or voice-* folder run with --voice-pool default
    under the default teacher and no training option (the first voice's tables and claim)."""
    for name, results, rob, voice, teacher in robustness_runs():
        if (voice == "first voice" and teacher == "default" and not training_options(results)
                and not results.get("eval_snap") and not in_voices_family(name)):
            yield name, results, rob


KEEP = 0.9  # the share of its gain over no language a robust agent keeps under a new voice (claims)


def kept(fraction: float) -> str:
    """A robustness fraction to two decimals, to three where two would round it onto the KEEP
    target (0.897 is not 0.90)."""
    return f"{fraction:.3f}" if KEEP - 0.005 <= fraction < KEEP + 0.005 else f"{fraction:.2f}"


def gain_text(rob: dict) -> str:
    """A robustness entry's gain over no language on the own split: "+0.10 ± 0.13"."""
    gain = rob["gain_own"]
    return f"{gain['mean']:+.2f} ± {gain['ci95']:.2f}"


def clear_gain(rob: dict) -> bool:
    """A setting's robustness entry has a gain over no language on the own split to keep: its 95%
    interval above 0 and its fraction defined."""
    gain = rob["gain_own"]
    return gain["mean"] - gain["ci95"] > 0 and rob.get("fraction") is not None


def in_voices_family(name: str) -> bool:
    """A folder of voices_table (it has a table of its own)."""
    return name.startswith("voice-") and name.endswith(tuple(VOICE_SUFFIXES))


def voice_table() -> list[str]:
    """Per rq1 (or voice-*) folder run with --voice-pool and no training option: pool H+F and no
    language under the pool's own test split and under the new voice, and pool H+F's robustness
    fraction."""
    out = ["| environment | train silence | no language, own / new voice | pool H+F, own / new voice "
           "| gain over none, own / new voice | robustness fraction | folder |", "|---" * 7 + "|"]
    rows = []
    for name, results, rob in voice_runs():
        none, pool = rob["none"], rob["pool_hf"]
        pair = lambda a, b: f"{a['mean']:.2f} ± {a['ci95']:.2f} / {b['mean']:.2f} ± {b['ci95']:.2f}"
        fraction = "undefined (no gain on the own split)" if pool["fraction"] is None else kept(pool['fraction'])
        silence = results.get("train_silence", 0)
        rows.append(((results["env"], silence),
                     f"| {env_label(results)} | {silence} | {pair(none['success_own'], none['success_voice'])} | "
                     f"{pair(pool['success_own'], pool['success_voice'])} | {pair(pool['gain_own'], pool['gain_voice'])} | {fraction} "
                     f"| {where(name)} |"))
    return out + [r for _, r in sorted(rows, key=lambda r: r[0])]


def voice_settings_table() -> list[str]:
    """Every language setting of the voice table's runs: success under the pool's own test split
    and under the new voice, with the setting's robustness fraction (its gain over no language
    under the new voice / under the own split) where its gain on the own split is clear (its 95%
    interval above 0), "no clear gain" where not; blank where a run did not evaluate that setting
    under the new voice."""
    settings = ORDER["rq1"]
    out = ["| environment | train silence | " + " | ".join(LABELS[s] for s in settings) + " | folder |",
           "|---" * (len(settings) + 3) + "|"]
    rows = []
    for name, results, rob in voice_runs():

        def cells(setting):
            r = rob.get(setting)
            if r is None:
                return ""
            both = f"{r['success_own']['mean']:.2f} / {r['success_voice']['mean']:.2f}"
            if setting == "none":
                return both
            return both + (f" ({kept(r['fraction'])})" if clear_gain(r) else " (no clear gain)")

        silence = results.get("train_silence", 0)
        rows.append(((results["env"], silence),
                     f"| {env_label(results)} | {silence} | " + " | ".join(cells(s) for s in settings) + f" | {where(name)} |"))
    return out + [r for _, r in sorted(rows, key=lambda r: r[0])]


def options_table() -> list[str]:
    """Pool H+F under the own test split and the new voice for each new-voice training option
    (the voice-* folders, which train only no language and pool H+F), beside the paper's default
    (the rq1 folder of the same environment and train silence)."""
    out = ["| environment | train silence | training option | pool H+F, own split | pool H+F, new voice "
           "| robustness fraction | wall, peak RSS | folder |", "|---" * 8 + "|"]
    default = "paper default (clean sentences)"
    runs = [(f, default) for f in sorted(HERE.glob("rq1-*/results.json"))]
    runs += [(f, None) for f in sorted(HERE.glob("voice-*/results.json"))]
    first = {name for name, _, _, voice, teacher in robustness_runs()
             if (voice, teacher) == ("first voice", "default") and not in_voices_family(name)}
    rows = []
    for folder, label in runs:
        results, info = load(folder.parent.name)
        rob = (results.get("robustness") or {}).get("pool_hf")
        if rob is None or variant(results) or folder.parent.name not in first:
            continue
        if label is None:
            label = training_options(results) or default
        fraction = "undefined" if rob["fraction"] is None else kept(rob['fraction'])
        own, voice = rob["success_own"], rob["success_voice"]
        silence = results.get("train_silence", 0)
        rows.append((results["env"], silence, label != default,
                     f"| {env_label(results)} | {silence} | {label} | {own['mean']:.2f} ± {own['ci95']:.2f} "
                     f"| {voice['mean']:.2f} ± {voice['ci95']:.2f} | {fraction} | {minutes(info['wall'])}, {info['rss']} "
                     f"| {where(folder.parent.name)} |"))
    return out + [r[-1] for r in sorted(rows, key=lambda r: r[:3])]  # per environment and silence, the default first


def retention(rob: dict) -> str:
    """Pool H+F's success under a voice, its robustness fraction and the per-seed fractions' range."""
    voice, seeds = rob["success_voice"], [f for f in rob.get("fraction_per_seed") or [] if f is not None]
    if not clear_gain(rob):  # a fraction of a gain within its interval of 0 says nothing
        return f"{voice['mean']:.2f} ± {voice['ci95']:.2f} (no clear gain to keep: {gain_text(rob)})"
    spread = f", seeds {min(seeds):.2f} to {max(seeds):.2f}" if seeds else ""
    return f"{voice['mean']:.2f} ± {voice['ci95']:.2f} ({kept(rob['fraction'])}{spread})"


# The folders of voices_table: voice-<env>[-s0.7][-<option>]<suffix>, the suffix naming the voice
# and the teacher (checked against what the folder's results say).
VOICE_SUFFIXES = {"-p1-stranger": ("stranger", "p = 1"), "-p1": ("first voice", "p = 1"),
                  "-stranger": ("stranger", "default"), "-first": ("first voice", "default")}


def voice_families() -> dict[tuple[str, str], dict[str, tuple[str, dict, dict]]]:
    """The voices_table folders by (family, teacher): {voice: (folder, robustness, results)}. A
    folder must hold what its name says, and the folders of a family and teacher must agree on the
    own-split successes (they evaluated the same agents)."""
    families: dict[tuple[str, str], dict[str, tuple[str, dict, dict]]] = {}
    for name, results, rob, voice, teacher in robustness_runs():
        if not in_voices_family(name):
            continue
        suffix = next(x for x in VOICE_SUFFIXES if name.endswith(x))
        if VOICE_SUFFIXES[suffix] != (voice, teacher):
            raise SystemExit(f"error: results/{name}/ holds the {voice} under the {teacher} teacher, not what "
                             f"its name says ({VOICE_SUFFIXES[suffix]}): rename the folder")
        families.setdefault((name[: -len(suffix)], teacher), {})[voice] = (name, rob, results)
    for voices in families.values():
        own = {tuple(round(voices[v][1][s]["success_own"]["mean"], 6) for s in ("none", "pool_hf")) for v in voices}
        if len(own) > 1:
            names = [voices[v][0] for v in VOICE_FILES.values() if v in voices]
            raise SystemExit(f"error: {', '.join(names)} disagree on the own-split successes ({sorted(own)}): "
                             "they did not evaluate the same agents; run them again from one commit")
    return families


FIRST_SEEDS = (0, 1, 2, 3, 4)  # the training seeds of every run but the seeds table's reruns


def first_seeds(results: dict) -> bool:
    return tuple(results.get("seeds") or ()) == FIRST_SEEDS


def voices_table() -> list[str]:
    """Pool H+F under its own test split, the first voice and the stranger, with the default
    teacher and with feedback at every step (p = 1), per environment, train silence and option
    (one row per family of voice-* folders): success ± CI, then (the robustness fraction: the
    gain over no language kept under that voice, and the range of the per-seed fractions)."""
    out = ["| environment | train silence | option | teacher | runs x episodes | no language, own split "
           "| pool H+F, own split | pool H+F, first voice (kept) | pool H+F, stranger (kept) | folder |",
           "|---" * 10 + "|"]
    rows = []
    for (family, teacher), voices in voice_families().items():
        names = [voices[v][0] for v in VOICE_FILES.values() if v in voices]
        name, rob, results = next(iter(voices.values()))
        if not first_seeds(results):
            continue  # a rerun with other training seeds: the seeds table has it
        none, pool = rob["none"]["success_own"], rob["pool_hf"]["success_own"]
        option = training_label(results)
        trained = {VOICE_FILES.get(Path(v).name) for v in results.get("train_voices") or []}
        cells = [retention(voices[v][1]["pool_hf"]) if v in voices else "trained on" if v in trained else ""
                 for v in VOICE_FILES.values()]
        rows.append(((results["env"], results.get("train_silence", 0), option != training_label({}), option,
                      teacher != "default", teacher),
                     f"| {results['env']} | {results.get('train_silence', 0)} | {option} | {teacher} "
                     f"| {size(results)} | {none['mean']:.2f} ± {none['ci95']:.2f} | {pool['mean']:.2f} ± {pool['ci95']:.2f} | "
                     + " | ".join(cells) + f" | {where(*names)} |"))
    return out + [r for _, r in sorted(rows, key=lambda r: r[0])]


TEACHERS = ("default", "p = 1")


def target_table() -> list[str]:
    """Issue 34's target for each training option and train silence, per environment: under the
    stranger, pool H+F keeps at least KEEP of its gain over no language at both teachers (where it
    has a clear gain), and its own-split success is not below the interval of the paper's training
    (the same environment and teacher, no train silence: silence training is an option too, and an
    agent that leans on language less keeps its gain more easily). From the voices_table folders,
    the largest run of each; a cell says "meets", or what misses, or which teacher was not run; the
    last column "meets" where every environment does, "no" where one misses, "not all run" otherwise."""
    default = training_label({})
    runs: dict[tuple[str, float, str], dict[str, dict]] = {}
    for (_, teacher), voices in voice_families().items():
        if "stranger" in voices and first_seeds(voices["stranger"][2]):
            results = voices["stranger"][2]
            key = (results["env"], float(results.get("train_silence", 0)), training_label(results))
            best = runs.setdefault(key, {}).get(teacher)
            if best is None or episodes(results) > episodes(best):
                runs[key][teacher] = results
    envs = sorted(ENVS)
    out = ["| train silence | option | " + " | ".join(envs) + " | all four |", "|---" * (len(envs) + 3) + "|"]
    for silence, option in sorted({(s, o) for _, s, o in runs}, key=lambda k: (k[0], k[1] != default, k[1])):
        found = {env: runs.get((env, silence, option), {}) for env in envs}
        cells = {env: target_cell(found[env], runs.get((env, 0.0, default), {})) for env in envs}
        verdicts = {verdict for verdict, _ in cells.values()}
        small = [env for env in envs if not all(at_protocol(r) for r in found[env].values())]
        verdict = ("no" if "misses" in verdicts else "not all run" if verdicts != {"meets"} else
                   f"meets, {' and '.join(small)} below 5 x 100" if small else "meets")
        out.append(f"| {silence:g} | {option} | " + " | ".join(text for _, text in cells.values()) + f" | {verdict} |")
    return out


def target_cell(found: dict[str, dict], paper: dict[str, dict]) -> tuple[str, str]:
    """One target_table cell: an option's stranger runs by teacher against the paper training's, as
    (verdict, text): "meets" / "misses" / "incomplete" / "not run", and the text that says it with
    each teacher's share of the gain kept and any own-split loss beyond the paper's interval."""
    if not found:
        return "not run", "not run"
    parts, missed = [], False
    for teacher in TEACHERS:
        results = found.get(teacher)
        if results is None:
            parts.append(f"{teacher}: not run")
            continue
        pool = results["robustness"]["pool_hf"]
        if clear_gain(pool):
            text = f"keeps {kept(pool['fraction'])}"
            missed |= pool["fraction"] < KEEP
        else:
            text = "no clear gain"
        own, base = pool["success_own"], paper.get(teacher)
        if base is None:
            text += ", no paper run to compare its own split with"
        else:
            base = base["robustness"]["pool_hf"]["success_own"]
            if own["mean"] < base["mean"] - base["ci95"]:
                text += f", own split {own['mean']:.2f} below the paper's {base['mean']:.2f} ± {base['ci95']:.2f}"
                missed = True
        parts.append(f"{teacher}{'' if at_protocol(results) else f' [{size(results)}]'}: {text}")
    verdict = "misses" if missed else "meets" if len(found) == len(TEACHERS) else "incomplete"
    return verdict, f"{verdict} ({'; '.join(parts)})"


def seeds_table() -> list[str]:
    """Issue 34's target over more training seeds: where a voices_table family was rerun with other
    seeds (``--seeds 5 6 7 8 9``), pool H+F under the stranger per seed set and over all of them
    together (the per-seed successes pooled, the gains paired by seed), each held to the paper
    training's own split over the same seeds and teacher, as target_table does."""
    from experiments.rq1 import robustness

    runs: dict[tuple, dict[tuple, tuple[str, dict]]] = {}
    for (_, teacher), voices in voice_families().items():
        if "stranger" in voices:
            name, _, results = voices["stranger"]
            key = (results["env"], float(results.get("train_silence", 0)), training_label(results), teacher)
            runs.setdefault(key, {})[tuple(results["seeds"])] = (name, results)

    def pooled(found: dict[tuple, tuple[str, dict]]) -> dict:
        """The robustness entry of pool H+F over every seed set of ``found`` together."""
        per_agent = lambda setting, wording: {"per_agent": [{"success": x} for _, (_, r) in sorted(found.items())
                                                            for x in r["robustness"][setting][f"success_{wording}_per_seed"]]}
        own, voice = ({s: per_agent(s, w) for s in ("none", "pool_hf")} for w in ("own", "voice"))
        return robustness(own, voice)

    default = training_label({})
    out = ["| environment | train silence | option | teacher | seeds | no language, own split | pool H+F, own split "
           "| pool H+F, stranger (kept) | paper training's pool H+F, own split | target | folder |", "|---" * 11 + "|"]
    keys = sorted((k for k, sets in runs.items() if len(sets) > 1), key=lambda k: (k[0], k[2] != default, k[1], k[2], k[3]))
    for env, silence, option, teacher in keys:
        sets, paper = runs[(env, silence, option, teacher)], runs.get((env, 0.0, default, teacher), {})
        groups = [{seeds: sets[seeds]} for seeds in sorted(sets)] + [sets]
        for group in groups:
            seeds = sorted(s for g in group for s in g)
            rob = pooled(group)
            base = {s: paper[s] for s in group if s in paper}
            if len(base) == len(group):
                base_own = pooled(base)["pool_hf"]["success_own"]
                base_text = f"{base_own['mean']:.2f} ± {base_own['ci95']:.2f}"
                lost = rob["pool_hf"]["success_own"]["mean"] < base_own["mean"] - base_own["ci95"]
            else:
                base_text, lost = "not run with these seeds", None
            pool = rob["pool_hf"]
            short = clear_gain(pool) and pool["fraction"] < KEEP
            verdict = ("misses" if short or lost else "meets" if lost is not None else "no paper run to compare")
            own = lambda r: f"{r['mean']:.2f} ± {r['ci95']:.2f}"
            out.append(f"| {env} | {silence:g} | {option} | {teacher} | {seeds[0]}-{seeds[-1]} ({len(seeds)}) "
                       f"| {own(rob['none']['success_own'])} | {own(pool['success_own'])} | {retention(pool)} | {base_text} "
                       f"| {verdict} | {where(*(name for name, _ in group.values()))} |")
    return out


def difficulty_table() -> list[str]:
    """One row per difficulty folder: the quadratic fit of efficiency gain on difficulty and the
    shape it describes (the paper's: a rise, then a decline, i.e. a concave fit peaking inside)."""
    out = ["| environment | train silence | configurations (left out: no expert length) | fit a x^2 + b x + c "
           "| shape over the observed difficulties | wall, peak RSS | folder |", "|---" * 7 + "|"]
    for folder in sorted(HERE.glob("difficulty-*/results.json")):
        results, info = load(folder.parent.name)
        a, b, c = results["quadratic_fit"]
        xs = [r["difficulty"] for r in results["rows"]]
        vertex = -b / (2 * a) if a else float("inf") if b > 0 else float("-inf")
        kind = "concave" if a < 0 else "convex"
        if min(xs) < vertex < max(xs):
            shape = (f"rises, then declines (peak at {vertex:.2f})" if a < 0
                     else f"falls, then rises (lowest at {vertex:.2f})")
        else:  # the vertex lies outside the observed difficulties: monotone over them
            rising = (vertex >= max(xs)) == (a < 0)
            shape = f"{'rising' if rising else 'falling'} throughout ({kind}, vertex at {vertex:.2f})"
        out.append(f"| {env_label(results)} | {results.get('train_silence', 0)} | {results['configurations']} "
                   f"({results.get('configurations_without_expert_length', 0)}; --configuration {results.get('configuration', 'label')}) "
                   f"| {a:+.2f} x^2 {b:+.2f} x {c:+.2f} | {shape} | {minutes(info['wall'])}, {info['rss']} "
                   f"| {where(folder.parent.name)} |")
    return out


def line_table(command: str, x_key: str) -> list[str]:
    """One row per result folder of ``command``: its train silence, then success at each ``x_key``."""
    out = []
    for folder in sorted(HERE.glob(f"{command}-*/results.json")):
        results, info = load(folder.parent.name)
        rows = results["rows"]
        if not out:
            out += ["| environment | train silence | runs x episodes | " + " | ".join(f"{x_key} = {r[x_key]}" for r in rows)
                    + " | wall, peak RSS | folder |", "|---" * (len(rows) + 5) + "|"]
        mode = f", disturbed: {results['disturb_mode']}" if results.get("disturb_mode") else ""
        out.append(f"| {results['env']}{mode} | {results.get('train_silence', 0)} | "
                   f"{rows[0]['runs']} x {rows[0]['episodes_per_run']} | " + " | ".join(cell(r) for r in rows)
                   + f" | {minutes(info['wall'])}, {info['rss']} | {where(folder.parent.name)} |")
    return out


def rq2_table(metric: str = "success") -> list[str]:
    """One row per environment, train silence and pre-training setting: ``metric`` on the unseen
    task after each number of adaptation trajectories, from every rq2 folder of that environment
    silence and runs x episodes (``rq2-metaworld-0shot``, the pre-trained agents before
    adaptation, joins ``rq2-metaworld``; 5 x 100 before 5 x 20); the cost column lists each
    folder's command once."""
    groups: dict[tuple, dict] = {}
    for folder in sorted(HERE.glob("rq2-*/results.json")):
        results, info = load(folder.parent.name)
        size = len(results["seeds"]) * results["eval_episodes"]
        group = groups.setdefault((results["env"] + variant(results), results.get("train_silence", 0), -size),
                                  {"rows": {}, "costs": [], "folders": []})
        for r in results["rows"]:
            group["rows"].setdefault(r["setting"], {})[r["shots"]] = r
        shots_here = "/".join(str(n) for n in results["shots"])
        group["costs"].append(f"{shots_here} shots: {minutes(info['wall'])}, {info['rss']}")
        group["folders"].append(folder.parent.name)
    shots = sorted({n for g in groups.values() for rows in g["rows"].values() for n in rows})
    out = ["| environment | train silence | pre-training language | runs x episodes | "
           + " | ".join(f"{n} shots" for n in shots) + " | wall, peak RSS | folder |", "|---" * (len(shots) + 6) + "|"]
    for (env, silence, _), group in sorted(groups.items()):
        order = [s for s in ORDER["rq2"] if s in group["rows"]]  # folders may split them
        order += [s for s in group["rows"] if s not in order]
        for i, (setting, rows) in enumerate((s, group["rows"][s]) for s in order):
            first = next(iter(rows.values()))
            cost, folders = ("; ".join(group["costs"]), where(*group["folders"])) if i == 0 else ("", "")
            out.append(f"| {env} | {silence} | {LABELS[setting]} | {first['runs']} x {first['episodes_per_run']} | "
                       + " | ".join(cell(rows[n], metric) if n in rows else "" for n in shots) + f" | {cost} | {folders} |")
    return out


def aligned_table() -> list[str]:
    """One row per aligned folder: each setting's success evaluated (and, for RQ2, adapted) with its
    own training language, then with the online teacher, "aligned / online"."""
    columns = ("none", "template_h", "template_f", "template_hf", "pool_h", "pool_f", "pool_hf")  # RQ1's and RQ2's
    out = ["| environment | rq | train silence | runs x episodes | " + " | ".join(LABELS[s] for s in columns)
           + " | wall, peak RSS | folder |", "|---" * (len(columns) + 6) + "|"]
    rows_out = []
    for folder in sorted(HERE.glob("aligned-*/results.json")):
        results, info = load(folder.parent.name)
        rows = {(r["setting"], r["evaluation"]): r for r in results["rows"]}
        aligned = next(e for _, e in rows if e.startswith("aligned"))  # RQ2's is "aligned adapt & eval"
        online = next(e for _, e in rows if not e.startswith("aligned"))
        cells = [f"{rows[s, aligned]['success_mean']:.2f} / {rows[s, online]['success_mean']:.2f}" if (s, aligned) in rows
                 else "" for s in columns]
        first = next(iter(rows.values()))
        # results written before aligned recorded its shots: the command line has them
        shots = results.get("shots") or next((int(x) for flag, x in zip(info["command"].split(), info["command"].split()[1:])
                                               if flag == "--shots"), None)
        rq = f"{results['rq']}" + (f" ({shots} shots)" if results["rq"] == 2 else "")
        rows_out.append(((results["env"], results["rq"], results.get("train_silence", 0)),
                         f"| {results['env']} | {rq} | {results.get('train_silence', 0)} | {first['runs']} x {first['episodes_per_run']} | "
                         + " | ".join(cells) + f" | {minutes(info['wall'])}, {info['rss']} | {where(folder.parent.name)} |"))
    return out + [r for _, r in sorted(rows_out, key=lambda r: r[0])]


def flag(command: str, name: str, default=None):
    """A flag's value on a command line (``--train-silence 0.7``), or ``default``."""
    words = command.split()
    return next((value for word, value in zip(words, words[1:]) if word == name), default)


MISTAKES = {"navigation": "Navigation", "pick_drop": "Object Pick/Drop", "bin": "Bin manipulation"}


def hindsight_table() -> list[str]:
    """One row per hindsight_mistakes folder and mistake type: how often (%) the agent's next action
    after a forced mistake is the expert's, no language against template H (± the standard
    deviation over the training seeds, as the paper's table), beside the paper's figures."""
    out = ["| train silence | mistake type | no language (%) | template H (%) | paper no language | paper template H "
           "| runs x probes | wall, peak RSS | folder |", "|---" * 9 + "|"]
    for folder in sorted(HERE.glob("hindsight_mistakes-*/results.json")):
        results, info = load(folder.parent.name)
        rows = {(r["mistake"], r["agent"]): r for r in results["rows"]}
        for i, (mistake, label) in enumerate(MISTAKES.items()):
            none, hind = rows[mistake, "none"], rows[mistake, "template_h"]
            pct = lambda r: f"{r['correct_mean']:.1f} ± {r['correct_std']:.1f}"
            cost = f"{minutes(info['wall'])}, {info['rss']}" if i == 0 else ""
            out.append(f"| {results.get('train_silence', flag(info['command'], '--train-silence', 0.0))} | {label} "
                       f"| {pct(none)} | {pct(hind)} | {none['paper_mean']} ± {none['paper_pm']} "
                       f"| {hind['paper_mean']} ± {hind['paper_pm']} | {none['runs']} x {none['probes']} | {cost} "
                       f"| {where(folder.parent.name) if i == 0 else ''} |")
    return out


# -- the paper's claims, each checked by one rule against the committed results -------------------

ENVS = ("homegrid", "messenger", "metaworld", "alfworld")
SILENCES = (0.0, 0.7)


def folder_name(command: str, env: str, silence: float) -> str:
    """The folder of a command's default run: ``rq1-homegrid``, ``rq1-homegrid-s0.7``."""
    return f"{command}-{env}" + ("-s0.7" if silence else "")


def loaded(name: str):
    return load(name)[0] if (HERE / name / "results.json").is_file() else None


def size(results: dict) -> str:
    """Runs x episodes (hindsight_mistakes: x probes per mistake type)."""
    return f"{len(results['seeds'])} x {results.get('eval_episodes', results.get('runs_per_mistake'))}"


def at_protocol(results: dict) -> bool:
    """The paper's 5 runs x 100 episodes (probes)."""
    return size(results) == "5 x 100"


def episodes(results: dict) -> int:
    """The evaluation episodes a run played in all (runs x episodes): which of two runs is larger."""
    return len(results["seeds"]) * results["eval_episodes"]


def stat(row: dict, metric: str = "success") -> tuple[float, float]:
    return row[f"{metric}_mean"], row[f"{metric}_ci95"]


def versus(a: tuple[float, float], b: tuple[float, float]) -> str:
    """Whether a (mean, 95% half-width) is above b: "holds" with the intervals apart, "holds, CIs
    overlap" above in mean only, "fails, CIs overlap" at or below in mean only, "fails" with the
    intervals apart."""
    apart = a[0] - a[1] > b[0] + b[1] or b[0] - b[1] > a[0] + a[1]
    return ("holds" if a[0] > b[0] else "fails") + ("" if apart else ", CIs overlap")


def rq1_rows(env: str, silence: float):
    results = loaded(folder_name("rq1", env, silence))
    if results is None:
        return None, None
    rows = {r["setting"]: r for r in results["rows"] if r.get("wording", "own split") == "own split"}
    return results, rows


def rq1_claim(env: str, silence: float, setting: str, rivals: tuple[str, ...] | None):
    """RQ1's ``setting`` against the best of ``rivals`` (None: every other setting)."""
    results, rows = rq1_rows(env, silence)
    if results is None or setting not in rows:
        return None
    best = max((s for s in rows if s != setting and (rivals is None or s in rivals)), key=lambda s: rows[s]["success_mean"])
    return results, (f"{versus(stat(rows[setting]), stat(rows[best]))} ({LABELS[setting]} "
                     f"{rows[setting]['success_mean']:.2f} vs {LABELS[best]} {rows[best]['success_mean']:.2f})")


def claim_rq1_pool_best(env, silence):
    return rq1_claim(env, silence, "pool_hf", None)


def claim_rq1_hf_above_none(env, silence):
    return rq1_claim(env, silence, "template_hf", ("none",))


def claim_rq1_hf_above_parts(env, silence):
    return rq1_claim(env, silence, "template_hf", ("template_h", "template_f"))


def rq2_groups() -> dict[tuple[str, float], tuple[dict, dict]]:
    """Per (environment, train silence): the largest-protocol RQ2 results of the default options,
    its rows by (setting, shots) merged over the folders that split them (as ``rq2_table``)."""
    best: dict = {}
    for folder in sorted(HERE.glob("rq2-*/results.json")):
        results, info = load(folder.parent.name)
        if variant(results, info["command"]):
            continue
        key = (results["env"], float(results.get("train_silence", 0)))
        n = len(results["seeds"]) * results["eval_episodes"]
        if key in best and best[key][0] > n:
            continue
        if key not in best or best[key][0] < n:
            best[key] = (n, results, {})
        best[key][2].update({(r["setting"], r["shots"]): r for r in results["rows"]})
    return {key: (results, rows) for key, (_, results, rows) in best.items()}


def claim_rq2_pool_adapts_best(env, silence):
    group = rq2_groups().get((env, silence))
    if group is None:
        return None
    results, rows = group
    shots = sorted(n for s, n in rows if s == "pool_hf" and n > 0)
    verdicts, figures = [], []
    for n in shots:
        best = max((s for s, m in rows if m == n and s != "pool_hf"), key=lambda s: rows[s, n]["success_mean"])
        verdicts.append(versus(stat(rows["pool_hf", n]), stat(rows[best, n])))
        figures.append((rows["pool_hf", n]["success_mean"], LABELS[best], rows[best, n]["success_mean"]))
    if len(set(verdicts)) == 1:
        summary = verdicts[0]
    elif all(v.endswith("CIs overlap") for v in verdicts):
        summary = "CIs overlap at every count"
    else:
        summary = "; ".join(f"{v} at {n}" for v, n in zip(verdicts, shots))
    others = {label for _, label, _ in figures}
    versus_text = (" / ".join(f"{b:.2f}" for _, _, b in figures) + f" ({others.pop()})" if len(others) == 1
                   else " / ".join(f"{b:.2f} ({label})" for _, label, b in figures))
    return results, (f"{summary} ({'/'.join(str(n) for n in shots)} shots: pool H+F "
                     + " / ".join(f"{a:.2f}" for a, _, _ in figures) + f" vs best other {versus_text})")


def claim_frequency_rises(env, silence):
    results = loaded(folder_name("frequency", env, silence))
    if results is None:
        return None
    rows = sorted(results["rows"], key=lambda r: r["p"])
    peak = max(rows, key=lambda r: r["success_mean"])
    shape = "" if peak is rows[-1] else f", peak at p = {peak['p']:g} ({peak['success_mean']:.2f})"
    return results, (f"{versus(stat(rows[-1]), stat(rows[0]))} (p = 0: {rows[0]['success_mean']:.2f} -> "
                     f"p = 1: {rows[-1]['success_mean']:.2f}{shape})")


def claim_frequency_p0_about_none(env, silence):
    results = loaded(folder_name("frequency", env, silence))
    _, rq1 = rq1_rows(env, silence)
    if results is None or rq1 is None:
        return None
    p0 = min(results["rows"], key=lambda r: r["p"])
    (a, da), (b, db) = stat(p0), stat(rq1["none"])
    verdict = "holds, CIs overlap" if abs(a - b) <= da + db else "fails"
    return results, f"{verdict} (pool H+F at p = 0 {a:.2f} ± {da:.2f} vs no language {b:.2f} ± {db:.2f}, RQ1's)"


def claim_corrupted(env, silence):
    results = loaded(folder_name("corrupted", env, silence))
    if results is None:
        return None
    rows = {r["condition"]: r for r in results["rows"]}
    disturbed, none = rows["Pool H+F / disturbed"], rows["No Language / empty"]
    return results, (f"{versus(stat(disturbed), stat(none))} (disturbed pool H+F {disturbed['success_mean']:.2f} "
                     f"vs no language {none['success_mean']:.2f})")


def aligned_rows(env, silence, rq=1):
    """The aligned folder of RQ1 (``aligned-homegrid``) or of RQ2 (``aligned-messenger-rq2``)."""
    results = loaded(folder_name("aligned", env, silence) + ("-rq2" if rq == 2 else ""))
    if results is None:
        return None, None, None, None
    rows = {(r["setting"], r["evaluation"]): r for r in results["rows"]}
    aligned = next(e for _, e in rows if e.startswith("aligned"))
    online = next(e for _, e in rows if not e.startswith("aligned"))
    return results, rows, aligned, online


def claim_aligned_improves(env, silence, rq=1):
    results, rows, aligned, online = aligned_rows(env, silence, rq)
    if results is None:
        return None
    settings = [s for s, e in rows if e == aligned and s != "none"]
    worse = [s for s in settings if rows[s, aligned]["success_mean"] <= rows[s, online]["success_mean"]]
    verdict = "holds" if not worse else f"holds for {len(settings) - len(worse)} of {len(settings)}"
    return results, verdict + "".join(
        f"; not {LABELS[s]} ({rows[s, online]['success_mean']:.2f} -> {rows[s, aligned]['success_mean']:.2f})" for s in worse)


def claim_aligned_below_pool(env, silence, rq=1):
    results, rows, aligned, online = aligned_rows(env, silence, rq)
    if results is None:
        return None
    best = max((s for s, e in rows if e == aligned and s != "pool_hf"), key=lambda s: rows[s, aligned]["success_mean"])
    return results, (f"{versus(stat(rows['pool_hf', online]), stat(rows[best, aligned]))} (pool H+F online "
                     f"{rows['pool_hf', online]['success_mean']:.2f} vs aligned {LABELS[best]} "
                     f"{rows[best, aligned]['success_mean']:.2f})")


def claim_new_voice(env, silence):
    runs = [(results, rob) for _, results, rob in voice_runs()
            if results["env"] == env and float(results.get("train_silence", 0)) == silence]
    if not runs:
        return None
    results, rob = max(runs, key=lambda run: episodes(run[0]))
    pool = rob["pool_hf"]
    if not clear_gain(pool):
        return results, f"no clear gain to keep (gain over no language on the own split {gain_text(pool)})"
    return results, f"{'holds' if pool['fraction'] >= KEEP else 'fails'} (robustness fraction {kept(pool['fraction'])})"


def claim_stranger(env, silence):
    """The paper-default pool-H+F agent under the stranger keeps at least 0.9 of its gain over no
    language under the default teacher and at p = 1 (voice-<env>[-s0.7]-stranger, -p1-stranger)."""
    family = "voice-" + env + ("-s0.7" if silence else "")
    found = [loaded(family + suffix) for suffix in ("-stranger", "-p1-stranger")]
    if None in found:
        return None
    mixed = len({size(results) for results in found}) > 1  # then each teacher's figure says its own size
    verdicts = []
    for results, teacher in zip(found, TEACHERS):
        pool = results["robustness"]["pool_hf"]
        below = "" if at_protocol(results) or not mixed else f" [{size(results)}]"
        if not clear_gain(pool):
            verdicts.append((None, f"{teacher}: no clear gain ({gain_text(pool)}){below}"))
        else:
            verdicts.append((pool["fraction"] >= KEEP, f"{teacher}: {kept(pool['fraction'])}{below}"))
    held = [ok for ok, _ in verdicts if ok is not None]  # a teacher without a clear gain has nothing to keep
    verdict = ("no clear gain to keep" if not held else "holds" if all(held) else "fails" if not any(held) else
               f"holds under the {'default teacher' if verdicts[0][0] else 'p = 1 teacher'} only")
    protocol = [results for results in found if at_protocol(results)]  # the cell's label: the larger run's
    return (protocol or found)[0], f"{verdict} ({'; '.join(text for _, text in verdicts)})"


def claim_difficulty(env, silence):
    results = loaded(folder_name("difficulty", env, silence))
    if results is None:
        return None
    a, b, _ = results["quadratic_fit"]
    xs = [r["difficulty"] for r in results["rows"]]
    vertex = -b / (2 * a) if a else float("nan")
    holds = a < 0 and min(xs) < vertex < max(xs)
    return results, ("holds (concave, peak at " if holds else "fails (" + ("concave" if a < 0 else "convex")
                     + ", vertex at ") + f"{vertex:.2f})"


def claim_hindsight(env, silence):
    if env != "homegrid":
        return None
    results = loaded(folder_name("hindsight_mistakes", env, silence))
    if results is None:
        return None
    rows = {(r["mistake"], r["agent"]): r for r in results["rows"]}
    none, hind = rows["navigation", "none"], rows["navigation", "template_h"]
    verdict = versus(stat(hind, "correct"), stat(none, "correct"))
    return results, f"{verdict} ({hind['correct_mean']:.1f} vs {none['correct_mean']:.1f} %)"


CLAIMS = (
    ("RQ1: pool H+F best", claim_rq1_pool_best),
    ("RQ1: template H+F above no language", claim_rq1_hf_above_none),
    ("RQ1: template H+F above template H and template F", claim_rq1_hf_above_parts),
    ("RQ2: pool H+F pre-training adapts best", claim_rq2_pool_adapts_best),
    ("frequency: success rises with p", claim_frequency_rises),
    ("frequency: at p = 0 pool H+F about no language", claim_frequency_p0_about_none),
    ("corrupted: disturbed pool H+F beats no language", claim_corrupted),
    ("aligned, RQ1: aligning the language improves every type", claim_aligned_improves),
    ("aligned, RQ1: no aligned setting beats pool H+F under the online teacher", claim_aligned_below_pool),
    ("aligned, RQ2: aligned adaptation and evaluation improve every type",
     lambda env, silence: claim_aligned_improves(env, silence, rq=2)),
    ("aligned, RQ2: no aligned setting beats pool H+F under the online teacher",
     lambda env, silence: claim_aligned_below_pool(env, silence, rq=2)),
    ("new voice: pool H+F keeps at least 0.9 of its gain", claim_new_voice),
    ("the stranger (issue 34): pool H+F keeps at least 0.9 of its gain, default teacher and p = 1", claim_stranger),
    ("difficulty: the gain rises, then declines with difficulty", claim_difficulty),
    ("hindsight: template H corrects a navigation mistake more often", claim_hindsight),
)


def verdict_cell(rule, env: str, silence: float) -> str:
    """A rule's verdict with its figures, and the runs x episodes where they are not 5 x 100."""
    found = rule(env, silence)
    if found is None:
        return "not run"
    results, text = found
    return text if at_protocol(results) else f"{text} [{size(results)}]"


def claims_table() -> list[str]:
    """Every claim of the paper checked by its rule (above) in every environment, trained without
    and with silence (0.7), from each command's default folder; "holds"/"fails" with the 95%
    intervals apart, "CIs overlap" where they do not; [5 x 20] marks a check below the protocol."""
    columns = [(env, silence) for env in ENVS for silence in SILENCES]
    out = ["| claim (paper) | " + " | ".join(f"{env}, silence {silence:g}" for env, silence in columns) + " |",
           "|---" * (len(columns) + 1) + "|"]
    for claim, rule in CLAIMS:
        out.append(f"| {claim} | " + " | ".join(verdict_cell(rule, env, silence) for env, silence in columns) + " |")
    return out


def headline_table() -> list[str]:
    """The two research questions per environment, as in ``claims_table``, with the folders."""
    out = ["| environment | RQ1: pool H+F best (no silence training) | RQ1, silence training 0.7 "
           "| RQ2: pool H+F adapts best (no silence training) | RQ2, silence training 0.7 |", "|---" * 5 + "|"]
    for env in ENVS:
        out.append(f"| {env} | " + " | ".join(verdict_cell(rule, env, silence) for rule in
                                              (claim_rq1_pool_best, claim_rq2_pool_adapts_best)
                                              for silence in SILENCES) + " |")
    return out


TABLES = {
    "rq1": rq1_table, "voice": voice_table, "voice-settings": voice_settings_table, "options": options_table,
    "voices": voices_table, "target": target_table, "seeds": seeds_table,
    "rq2": rq2_table, "rq2-return": lambda: rq2_table("return"),
    "frequency": lambda: line_table("frequency", "p"), "corrupted": lambda: line_table("corrupted", "condition"),
    "aligned": aligned_table, "difficulty": difficulty_table, "hindsight": hindsight_table,
    "claims": claims_table, "headline": headline_table,
}


def render(name: str) -> str:
    """Table ``name`` as printed: its lines, without a trailing newline."""
    return "\n".join(TABLES[name]())


# The documents that show tables hold each between a pair of markers, filled by --update.
DOCUMENTS = (HERE / "README.md", HERE.parent / "README.md")
BLOCK = re.compile(r"(<!-- tables.py (?P<name>[a-z0-9-]+) -->\n)(?P<table>.*?)(<!-- /tables.py -->)", re.S)


def fill(text: str) -> str:
    """``text`` with every marked block holding what ``render`` prints for its name now."""
    def table(match: re.Match) -> str:
        if match["name"] not in TABLES:
            raise SystemExit(f"error: no table {match['name']!r} in a <!-- tables.py --> marker: choose from {', '.join(TABLES)}")
        return f"{match[1]}{render(match['name'])}\n{match[4]}"
    return BLOCK.sub(table, text)


def update(paths) -> None:
    for path in map(Path, paths):
        text = path.read_text()
        filled = fill(text)
        if filled != text:
            scratch = path.with_name(f".{path.name}.tmp")
            scratch.write_text(filled)
            scratch.replace(path)
            print(f"updated {path}")


def main(argv=None) -> None:
    which = list(argv if argv is not None else sys.argv[1:]) or list(TABLES)
    if which[0] == "--update":
        return update(which[1:] or [d for d in DOCUMENTS if d.exists()])
    unknown = [name for name in which if name not in TABLES]
    if unknown:
        raise SystemExit(f"error: no table {unknown[0]!r}: choose from {', '.join(TABLES)}")
    for name in which:
        print(render(name), end="\n\n")


if __name__ == "__main__":
    main()
