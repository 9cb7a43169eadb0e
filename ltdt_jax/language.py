"""Inspect paraphrase pools from the command line.

    python -m ltdt_jax.language validate POOL.json [POOL.json ...]
    python -m ltdt_jax.language stats POOL.json [--json]

``validate`` loads each file with the same checks as data generation and evaluation and exits
with status 1 on the first error. ``stats`` prints the numbers the paper's Appendix Table
reports (hindsight and foresight templates, augmented sentences per template), the sizes of the
train / validation / test parts, and distinct words, so a pool's diversity can be compared with
the paper's. A registered environment's name may stand in for its shipped pool file.
"""
from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from pathlib import Path
from typing import Sequence

from envs.pools import KINDS, SPLITS, Pool, PoolError, load_pool

# The paper's Appendix Table: (hindsight templates, foresight templates, sentences per template).
PAPER_TABLE = {
    "homegrid": (20, 9, 70),
    "alfworld": (4, 4, 200),
    "messenger": (4, 4, 80),
    "metaworld": (2, 6, 180),
}

_SLOT = re.compile(r"\{[^{}]*\}")
_WORD = re.compile(r"[a-z]+(?:'[a-z]+)?")


def words(sentence: str) -> list[str]:
    """Lower-case words of a sentence, slots like ``{direction}`` left out."""
    return _WORD.findall(_SLOT.sub(" ", sentence).lower())


def pool_stats(pool: Pool) -> dict:
    """The pool's size and diversity figures as a JSON-ready dict."""
    per_template = []
    for key, template in pool.templates.items():
        vocab = {w for s in template.paraphrases for w in words(s)}
        per_template.append(
            {
                "key": key,
                "kind": template.kind,
                "slots": sorted(template.slots),
                "paraphrases": len(template.paraphrases),
                **{split: len(template.part(split)) for split in SPLITS},
                "distinct_words": len(vocab),
                "mean_words": round(statistics.fmean(len(words(s)) for s in template.paraphrases), 2),
            }
        )
    by_kind = {}
    for kind in KINDS:
        rows = [r for r in per_template if r["kind"] == kind]
        sentences = [s for k in pool.keys(kind) for s in pool.templates[k].paraphrases]
        by_kind[kind] = {
            "templates": len(rows),
            "paraphrases": sum(r["paraphrases"] for r in rows),
            "distinct_words": len({w for s in sentences for w in words(s)}),
        }
    counts = [r["paraphrases"] for r in per_template]
    everything = [s for t in pool.templates.values() for s in (t.template, *t.paraphrases)]
    return {
        "env": pool.env,
        "path": pool.path,
        "split": dict(pool.split),
        "templates": by_kind,
        "paraphrases_per_template": {
            "min": min(counts),
            "median": statistics.median(counts),
            "max": max(counts),
        },
        "distinct_words": len({w for s in everything for w in words(s)}),
        "per_template": per_template,
    }


def format_stats(stats: dict) -> str:
    """The stats as a short human-readable report."""
    per = stats["paraphrases_per_template"]
    hind, fore = stats["templates"]["hindsight"], stats["templates"]["foresight"]
    lines = [
        f"pool {stats['path']} (env {stats['env'] or '?'})",
        f"templates: {hind['templates']} hindsight, {fore['templates']} foresight",
        f"paraphrases per template: min {per['min']}, median {per['median']}, max {per['max']}",
        "split: " + ", ".join(f"{name} {stats['split'][name]:g}" for name in SPLITS),
        f"distinct words: {stats['distinct_words']} in all "
        f"({hind['distinct_words']} hindsight, {fore['distinct_words']} foresight)",
    ]
    paper = PAPER_TABLE.get(stats["env"])
    if paper:
        lines.append(
            f"paper's Appendix Table for {stats['env']}: {paper[0]} hindsight, {paper[1]} foresight, "
            f"{paper[2]} sentences per template"
        )
    width = max(len(r["key"]) for r in stats["per_template"])
    lines.append("")
    lines.append(f"{'template':<{width}}  kind       total  train  val  test  words  words/sentence")
    for r in stats["per_template"]:
        lines.append(
            f"{r['key']:<{width}}  {r['kind']:<9}  {r['paraphrases']:>5}  {r['train']:>5}  "
            f"{r['validation']:>3}  {r['test']:>4}  {r['distinct_words']:>5}  {r['mean_words']:>14}"
        )
    return "\n".join(lines)


def resolve_pool_path(name: str) -> Path:
    """A pool file path; a registered environment's name means its shipped pool."""
    path = Path(name)
    if path.exists() or path.suffix == ".json":
        return path
    from envs.registry import KNOWN_ENVS, get_spec

    if name in KNOWN_ENVS:
        try:
            return Path(get_spec(name).pool_path)
        except Exception as err:  # noqa: BLE001 - an env package that fails to import, or has no SPEC
            raise PoolError(
                f"cannot read the pool path of environment {name!r} ({type(err).__name__}: {err}); "
                "pass the pool JSON file instead"
            ) from None
    raise PoolError(f"{name} is neither a pool file nor an environment name ({', '.join(KNOWN_ENVS)})")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ltdt_jax.language", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    validate = commands.add_parser("validate", help="check pool files; exit 1 on the first error")
    validate.add_argument("pools", nargs="+", help="pool JSON files (or environment names)")
    stats = commands.add_parser("stats", help="templates, paraphrases per template, distinct words")
    stats.add_argument("pools", nargs="+", help="pool JSON files (or environment names)")
    stats.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)

    reports = []
    for name in args.pools:
        try:
            pool = load_pool(resolve_pool_path(name))
        except PoolError as err:
            print(f"error: {err}", file=sys.stderr)
            return 1
        if args.command == "validate":
            n = sum(len(t.paraphrases) for t in pool.templates.values())
            print(f"ok: {pool.path}: {len(pool.templates)} templates, {n} paraphrases")
        else:
            reports.append(pool_stats(pool))
    if args.command == "stats":
        if args.json:
            print(json.dumps(reports if len(reports) > 1 else reports[0], indent=2))
        else:
            print("\n\n".join(format_stats(r) for r in reports))
    return 0


if __name__ == "__main__":
    sys.exit(main())
