"""``--from-minari NAME ...``: an experiment trains from Minari datasets (exported with
``python -m ltdt_jax.minari_io export ... --minari NAME``) instead of generating its data, in a run
directory of its own (``runs/<command>-<env>-<preset>-minari-<names>`` unless ``--run-dir`` says).

Each Minari dataset holds one task set in one language setting (recorded at export); a command
asking for a (task set, setting) finds the dataset that holds it, reads its first N episodes (N as
the command would generate; all of them if there are fewer), embeds their text through the
sentence cache, and keeps the result as an ordinary dataset under ``<data>/minari-.../<setting>``,
so agents, resume and evaluation work as with generated data.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

from experiments.checked_files import digest, file_digest
from experiments.error_exit import UsageError
from ltdt_jax import minari_import
from ltdt_jax.data import load_dataset, write_dataset


def check_names(names: Sequence[str], env: str) -> None:
    """Refuse, before any work, Minari datasets that are not there or hold another environment."""
    try:
        import minari  # noqa: F401  (the optional dependency, needed only with --from-minari)
    except ImportError:
        raise UsageError("--from-minari needs the minari package: pip install -e '.[minari]'") from None
    held = []
    for name in names:
        try:
            held.append(minari_import.describe(name))
        except (FileNotFoundError, ValueError) as err:
            raise UsageError(f"--from-minari {name}: {err}") from None
    wrong = [f"{h['id']} ({h['env']})" for h in held if h["env"] != env]
    if wrong:
        raise UsageError(f"--from-minari: {', '.join(wrong)} hold data of another environment than --env {env}")


def datasets(ctx, task_set: str, num: int, settings: Sequence[str]) -> dict[str, Path]:
    """What ``RunDirectory.datasets`` returns, read from the Minari datasets of ``--from-minari``."""
    held = [minari_import.describe(name) for name in ctx.args.from_minari]  # checked by check_names
    out = {}
    for setting in settings:
        # As generation does, --train-silence applies to every setting but no language.
        silence = 0.0 if setting == "none" else float(getattr(ctx.args, "train_silence", 0.0))
        match = [h for h in held if h["task_set"] == task_set and h["language_setting"] == setting
                 and h["train_silence"] == silence]
        if not match:
            have = "; ".join(f"{h['id']}: task set {h['task_set']}, language {h['language_setting']}, "
                             f"train silence {h['train_silence']:g}" for h in held)
            raise UsageError(f"--from-minari: no dataset holds task set {task_set!r} in language {setting!r} with "
                             f"train silence {silence:g} (given: {have}); export one, or choose the settings "
                             "with --settings")
        source = match[0]
        n = min(num, source["episodes"])
        if n < num:
            ctx.log(f"{source['id']} has {source['episodes']} episodes; training on all of them (asked for {num})")
        key = digest({"minari": source["id"], "data": file_digest(source["data_file"]), "num": n,
                      "encoder": ctx.args.encoder})
        path = ctx.data_root / f"minari-{source['id'].replace('/', '_')}-n{n}-{key}" / setting
        if not (path / "meta.json").is_file() and not ctx.other_process_writes():
            ctx.log(f"reading {n} episodes of the Minari dataset {source['id']} into {path}")
            write_dataset(minari_import.from_minari(source["id"], ctx.encoder, num=n, atlas=ctx.sprite_atlas()), path,
                          overwrite=True)
        ctx.sync_processes(f"minari {path.parent.name}", written=[path / "meta.json"])
        load_dataset(path, verify_checksums=False)  # fail early on a damaged cache
        out[setting] = path
    return out
