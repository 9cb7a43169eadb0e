"""``python -m ltdt_jax.minari_io export DATASET_DIR --minari NAME``: the Minari export command.

It writes a generated dataset directory as a Minari dataset (``ltdt_jax.minari_export``);
``--from-minari NAME`` reads one back (``ltdt_jax.minari_import``). ``python -m ltdt_jax.data export
...``, the export's first home, hands its arguments to this command.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ltdt_jax.data import DatasetError
from ltdt_jax.minari_export import REFERENCE_EPISODES, to_minari


def main(argv=None) -> None:
    """``python -m ltdt_jax.minari_io export DATASET_DIR --minari NAME``."""
    parser = argparse.ArgumentParser(prog="python -m ltdt_jax.minari_io", description="Minari datasets.")
    commands = parser.add_subparsers(dest="command", required=True)
    export = commands.add_parser("export", help="write a generated dataset directory as a Minari dataset")
    export.add_argument("dataset", type=Path, help="a dataset directory, e.g. runs/<run>/data/<key>/pool_hf")
    export.add_argument("--minari", required=True, metavar="NAME",
                        help="Minari dataset id, e.g. ltdt/toy-pool_hf-v0, written under $MINARI_DATASETS_PATH "
                             "(default ~/.minari/datasets)")
    export.add_argument("--overwrite", action="store_true", help="replace a Minari dataset of that id")
    export.add_argument("--author", default=None, help="author recorded in the Minari metadata (default: git "
                        "config user.name)")
    export.add_argument("--author-email", default=None, help="author's contact (default: git config user.email)")
    export.add_argument("--code-permalink", default=None, help="link to the code version that made the data "
                        "(default: this repository's commit, from git)")
    export.add_argument("--reference-episodes", type=int, default=None, metavar="N",
                        help=f"evaluation episodes of the random policy and of the expert behind ref_min_score and "
                             f"ref_max_score (default {REFERENCE_EPISODES}; ALFWorld: none; 0: none)")
    export.add_argument("--no-infos", action="store_true",
                        help="do not replay the episodes to record each step's info (expert action, feedback keys)")
    args = parser.parse_args(argv)
    if args.reference_episodes is not None and args.reference_episodes < 0:
        parser.error(f"--reference-episodes must be 0 or more, got {args.reference_episodes}")
    try:
        out = to_minari(args.dataset, args.minari, author=args.author, author_email=args.author_email,
                        code_permalink=args.code_permalink, overwrite=args.overwrite, infos=not args.no_infos,
                        reference_episodes=args.reference_episodes)
    except (DatasetError, ValueError, FileExistsError) as err:
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        raise SystemExit(2)
    print(f"wrote Minari dataset {args.minari}: {out.total_episodes} episodes, {out.total_steps} steps, "
          f"in {Path(out.storage.data_path).parent}")


if __name__ == "__main__":
    main()
