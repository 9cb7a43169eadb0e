"""Print the README's result tables from the committed result folders under results/.

    python results/tables.py            # every table
    python results/tables.py rq1        # the tables of one command

Each folder holds a command's results.json (rows with success_mean / success_ci95 over runs) and
command.txt (the command line, wall time and peak RSS that results/sweep.sh recorded).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).parent
ORDER = {"rq1": ("none", "template_h", "template_f", "template_hf", "pool_hf"), "rq2": ("none", "pool_h", "pool_f", "pool_hf")}
LABELS = {"none": "no language", "template_h": "template H", "template_f": "template F",
          "template_hf": "template H+F", "pool_hf": "pool H+F", "pool_h": "pool H", "pool_f": "pool F"}


def load(name: str):
    folder = HERE / name
    results = json.loads((folder / "results.json").read_text())
    lines = (folder / "command.txt").read_text().splitlines()
    # "total wall" (where a run was resumed after a kill) is the sum of its parts
    total = [l.removeprefix("total wall ") for l in lines if l.startswith("total wall ")]
    wall = total[0] if total else lines[1].removeprefix("wall ")
    return results, {"command": lines[0], "wall": wall, "rss": lines[2].removeprefix("peak RSS ")}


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
    runs, episodes = len(results["seeds"]), results["eval_episodes"]
    return results["env"] + ("" if (runs, episodes) == (5, 100) else f" ({runs} x {episodes})")


def rq1_table() -> list[str]:
    out = ["| environment | train silence | runs x episodes | " + " | ".join(LABELS[s] for s in ORDER["rq1"])
           + " | wall, peak RSS |", "|---" * (len(ORDER["rq1"]) + 4) + "|"]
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
        row = f"| {results['env']}{variant(results, info['command'])} | {results.get('train_silence', 0)} | {runs} | " + " | ".join(cells)
        if row in seen:  # a later command that reused this run's agents and evaluations (e.g. its --voice-pool rerun)
            continue
        seen.add(row)
        out.append(row + f" | {minutes(info['wall'])}, {info['rss']} |")
    return out


def training_options(results: dict) -> str:
    """The new-voice training options a run used, as its command line names them ("" if none)."""
    return ", ".join(name for name, on in (
        (f"--word-noise {results.get('word_noise')}", results.get("word_noise")),
        ("--mix-parts", results.get("mix_parts")), ("--pool-styles", results.get("pool_styles"))) if on)


def voice_runs():
    """(results, robustness) of every rq1 or voice-* folder run with --voice-pool and no
    training option."""
    for folder in sorted(HERE.glob("rq1-*/results.json")) + sorted(HERE.glob("voice-*/results.json")):
        results, _ = load(folder.parent.name)
        rob = results.get("robustness")
        if rob and "pool_hf" in rob and not training_options(results):
            yield results, rob


def voice_table() -> list[str]:
    """Per rq1 (or voice-*) folder run with --voice-pool and no training option: pool H+F and no
    language under the pool's own test split and under the new voice, and pool H+F's robustness
    fraction."""
    out = ["| environment | train silence | no language, own / new voice | pool H+F, own / new voice "
           "| gain over none, own / new voice | robustness fraction |", "|---" * 6 + "|"]
    rows = []
    for results, rob in voice_runs():
        none, pool = rob["none"], rob["pool_hf"]
        pair = lambda a, b: f"{a['mean']:.2f} ± {a['ci95']:.2f} / {b['mean']:.2f} ± {b['ci95']:.2f}"
        fraction = "undefined (no gain on the own split)" if pool["fraction"] is None else f"{pool['fraction']:.2f}"
        silence = results.get("train_silence", 0)
        rows.append(((results["env"], silence),
                     f"| {env_label(results)} | {silence} | {pair(none['success_own'], none['success_voice'])} | "
                     f"{pair(pool['success_own'], pool['success_voice'])} | {pair(pool['gain_own'], pool['gain_voice'])} | {fraction} |"))
    return out + [r for _, r in sorted(rows, key=lambda r: r[0])]


def voice_settings_table() -> list[str]:
    """Every language setting of the voice table's runs: success under the pool's own test split
    and under the new voice, with the setting's robustness fraction (its gain over no language
    under the new voice / under the own split) where its gain on the own split is clear (its 95%
    interval above 0), "no clear gain" where not; blank where a run did not evaluate that setting
    under the new voice."""
    settings = ORDER["rq1"]
    out = ["| environment | train silence | " + " | ".join(LABELS[s] for s in settings) + " |", "|---" * (len(settings) + 2) + "|"]
    rows = []
    for results, rob in voice_runs():

        def cells(setting):
            r = rob.get(setting)
            if r is None:
                return ""
            both = f"{r['success_own']['mean']:.2f} / {r['success_voice']['mean']:.2f}"
            if setting == "none":
                return both
            gain = r["gain_own"]
            clear = gain["mean"] - gain["ci95"] > 0 and r.get("fraction") is not None
            return both + (f" ({r['fraction']:.2f})" if clear else " (no clear gain)")

        silence = results.get("train_silence", 0)
        rows.append(((results["env"], silence),
                     f"| {env_label(results)} | {silence} | " + " | ".join(cells(s) for s in settings) + " |"))
    return out + [r for _, r in sorted(rows, key=lambda r: r[0])]


def options_table() -> list[str]:
    """Pool H+F under the own test split and the new voice for each new-voice training option
    (the voice-* folders, which train only no language and pool H+F), beside the paper's default
    (the rq1 folder of the same environment and train silence)."""
    out = ["| environment | train silence | training option | pool H+F, own split | pool H+F, new voice "
           "| robustness fraction | wall, peak RSS |", "|---" * 7 + "|"]
    default = "paper default (clean sentences)"
    runs = [(f, default) for f in sorted(HERE.glob("rq1-*/results.json"))]
    runs += [(f, None) for f in sorted(HERE.glob("voice-*/results.json"))]
    rows = []
    for folder, label in runs:
        results, info = load(folder.parent.name)
        rob = (results.get("robustness") or {}).get("pool_hf")
        if rob is None or variant(results):
            continue
        if label is None:
            label = training_options(results) or default
        fraction = "undefined" if rob["fraction"] is None else f"{rob['fraction']:.2f}"
        own, voice = rob["success_own"], rob["success_voice"]
        silence = results.get("train_silence", 0)
        rows.append((results["env"], silence, label != default,
                     f"| {env_label(results)} | {silence} | {label} | {own['mean']:.2f} ± {own['ci95']:.2f} "
                     f"| {voice['mean']:.2f} ± {voice['ci95']:.2f} | {fraction} | {minutes(info['wall'])}, {info['rss']} |"))
    return out + [r[-1] for r in sorted(rows, key=lambda r: r[:3])]  # per environment and silence, the default first


def difficulty_table() -> list[str]:
    """One row per difficulty folder: the quadratic fit of efficiency gain on difficulty and the
    shape it describes (the paper's: a rise, then a decline, i.e. a concave fit peaking inside)."""
    out = ["| environment | train silence | configurations (left out: no expert length) | fit a x^2 + b x + c "
           "| shape over the observed difficulties | wall, peak RSS |", "|---" * 6 + "|"]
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
                   f"| {a:+.2f} x^2 {b:+.2f} x {c:+.2f} | {shape} | {minutes(info['wall'])}, {info['rss']} |")
    return out


def line_table(command: str, x_key: str) -> list[str]:
    """One row per result folder of ``command``: its train silence, then success at each ``x_key``."""
    out = []
    for folder in sorted(HERE.glob(f"{command}-*/results.json")):
        results, info = load(folder.parent.name)
        rows = results["rows"]
        if not out:
            out += ["| environment | train silence | runs x episodes | " + " | ".join(f"{x_key} = {r[x_key]}" for r in rows)
                    + " | wall, peak RSS |", "|---" * (len(rows) + 4) + "|"]
        mode = f", disturbed: {results['disturb_mode']}" if results.get("disturb_mode") else ""
        out.append(f"| {results['env']}{mode} | {results.get('train_silence', 0)} | "
                   f"{rows[0]['runs']} x {rows[0]['episodes_per_run']} | " + " | ".join(cell(r) for r in rows)
                   + f" | {minutes(info['wall'])}, {info['rss']} |")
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
                                  {"rows": {}, "costs": []})
        for r in results["rows"]:
            group["rows"].setdefault(r["setting"], {})[r["shots"]] = r
        shots_here = "/".join(str(n) for n in results["shots"])
        group["costs"].append(f"{shots_here} shots: {minutes(info['wall'])}, {info['rss']}")
    shots = sorted({n for g in groups.values() for rows in g["rows"].values() for n in rows})
    out = ["| environment | train silence | pre-training language | runs x episodes | "
           + " | ".join(f"{n} shots" for n in shots) + " | wall, peak RSS |", "|---" * (len(shots) + 5) + "|"]
    for (env, silence, _), group in sorted(groups.items()):
        order = [s for s in ORDER["rq2"] if s in group["rows"]]  # folders may split them
        order += [s for s in group["rows"] if s not in order]
        for i, (setting, rows) in enumerate((s, group["rows"][s]) for s in order):
            first = next(iter(rows.values()))
            cost = "; ".join(group["costs"]) if i == 0 else ""
            out.append(f"| {env} | {silence} | {LABELS[setting]} | {first['runs']} x {first['episodes_per_run']} | "
                       + " | ".join(cell(rows[n], metric) if n in rows else "" for n in shots) + f" | {cost} |")
    return out


def aligned_table() -> list[str]:
    """One row per aligned folder: each setting's success evaluated (and, for RQ2, adapted) with its
    own training language, then with the online teacher, "aligned / online"."""
    columns = ("none", "template_h", "template_f", "template_hf", "pool_h", "pool_f", "pool_hf")  # RQ1's and RQ2's
    out = ["| environment | rq | train silence | runs x episodes | " + " | ".join(LABELS[s] for s in columns)
           + " | wall, peak RSS |", "|---" * (len(columns) + 5) + "|"]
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
                         + " | ".join(cells) + f" | {minutes(info['wall'])}, {info['rss']} |"))
    return out + [r for _, r in sorted(rows_out, key=lambda r: r[0])]


def main(argv=None) -> None:
    which = (argv or sys.argv[1:]) or ["rq1", "voice", "voice-settings", "options", "rq2", "frequency", "corrupted", "aligned", "difficulty"]
    if "rq1" in which:
        print("\n".join(rq1_table()), end="\n\n")
    if "voice" in which:
        print("\n".join(voice_table()), end="\n\n")
    if "voice-settings" in which:
        print("\n".join(voice_settings_table()), end="\n\n")
    if "options" in which:
        print("\n".join(options_table()), end="\n\n")
    if "rq2" in which:
        print("\n".join(rq2_table()), end="\n\n")
        print("\n".join(rq2_table("return")), end="\n\n")
    if "frequency" in which:
        print("\n".join(line_table("frequency", "p")), end="\n\n")
    if "corrupted" in which:
        print("\n".join(line_table("corrupted", "condition")), end="\n\n")
    if "aligned" in which:
        print("\n".join(aligned_table()), end="\n\n")
    if "difficulty" in which:
        print("\n".join(difficulty_table()), end="\n\n")


if __name__ == "__main__":
    main()
