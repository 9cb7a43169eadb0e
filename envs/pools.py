"""Paraphrase pools and the realisation of a step's hindsight and foresight (layer 1, no JAX).

A pool file is JSON, one per environment, shipped beside the environment's code::

    {
      "env": "messenger",
      "format_version": 1,
      "split": {"train": 0.8, "validation": 0.1, "test": 0.1},
      "templates": {
        "<key>": {
          "kind": "hindsight" | "foresight",
          "template": "Move {direction} to reach the {target}.",
          "paraphrases": ["Head {direction}; the {target} is that way.", ...]
        },
        ...
      }
    }

Every paraphrase has exactly the template's slots. The paraphrases of each template are split by
fixed index ranges: the first ``train`` fraction is the train part, the next ``validation``
fraction the validation part, the rest the test part. Training data only ever uses the train part;
evaluation teachers use the test part, so an agent is evaluated on wordings it never saw.
"""
from __future__ import annotations

import dataclasses
import json
import string
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from envs.base import Feedback

KINDS = ("hindsight", "foresight")
SPLITS = ("train", "validation", "test")
DEFAULT_SPLIT = {"train": 0.8, "validation": 0.1, "test": 0.1}
FORMAT_VERSION = 1

# The training-language settings. "none" is silence; "template_*" use the hand-written template;
# "pool_*" sample a paraphrase of the template from the pool; h / f / hf pick the parts.
SETTINGS = ("none", "template_h", "template_f", "template_hf", "pool_h", "pool_f", "pool_hf")


class PoolError(ValueError):
    """A pool file is malformed; the message names the file, the template key and the fix."""


def slot_names(sentence: str) -> frozenset[str]:
    """The named ``{slots}`` of a sentence."""
    names = set()
    for _, field, _, _ in string.Formatter().parse(sentence):
        if field is not None:
            if not field.isidentifier():
                raise ValueError(f"slot {{{field}}} in {sentence!r} is not a plain name")
            names.add(field)
    return frozenset(names)


@dataclasses.dataclass(frozen=True)
class Template:
    key: str
    kind: str
    template: str
    paraphrases: tuple[str, ...]
    slots: frozenset[str]
    bounds: Mapping[str, tuple[int, int]]  # split name -> [start, stop) into paraphrases

    def part(self, split: str) -> tuple[str, ...]:
        start, stop = self.bounds[split]
        return self.paraphrases[start:stop]


def split_bounds(n: int, split: Mapping[str, float]) -> dict[str, tuple[int, int]]:
    """Fixed index ranges of the train / validation / test parts of ``n`` paraphrases."""
    train_end = int(np.floor(n * split["train"] + 1e-9))
    val_end = int(np.floor(n * (split["train"] + split["validation"]) + 1e-9))
    return {"train": (0, train_end), "validation": (train_end, val_end), "test": (val_end, n)}


@dataclasses.dataclass(frozen=True)
class Pool:
    """A validated paraphrase pool."""

    env: str
    path: str
    split: Mapping[str, float]
    templates: Mapping[str, Template]

    def keys(self, kind: str | None = None) -> list[str]:
        return [k for k, t in self.templates.items() if kind is None or t.kind == kind]

    def _get(self, feedback: Feedback) -> Template:
        try:
            template = self.templates[feedback.key]
        except KeyError:
            raise KeyError(
                f"template key {feedback.key!r} is not in the pool {self.path}; "
                f"known keys: {sorted(self.templates)}"
            ) from None
        if set(feedback.slots) != template.slots:
            raise ValueError(
                f"feedback for {feedback.key!r} fills slots {sorted(feedback.slots)} but the "
                f"template has {sorted(template.slots)}"
            )
        return template

    def template_text(self, feedback: Feedback) -> str:
        """The hand-written template with its slots filled."""
        template = self._get(feedback)
        return template.template.format_map(dict(feedback.slots))

    def sample_text(self, feedback: Feedback, rng: np.random.Generator, split: str = "train") -> str:
        """A paraphrase drawn uniformly from ``split`` of the template's pool, slots filled."""
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; choose one of {SPLITS}")
        part = self._get(feedback).part(split)
        if not part:  # only possible when the file gives this split a fraction of 0
            raise ValueError(
                f"the {split} part of template {feedback.key!r} in {self.path} is empty (its "
                f"split fraction is {self.split[split]}); give that split a fraction above 0"
            )
        return part[int(rng.integers(len(part)))].format_map(dict(feedback.slots))


def load_pool(path: str | Path) -> Pool:
    """Load and validate a pool file; raise ``PoolError`` naming the file and what is wrong."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text(encoding="utf-8"), object_pairs_hook=_reject_duplicate_keys)
    except FileNotFoundError:
        raise PoolError(f"pool file {path} does not exist") from None
    except IsADirectoryError:
        raise PoolError(f"pool file {path} is a directory; pass the pool's JSON file") from None
    except UnicodeDecodeError as err:
        raise PoolError(f"pool file {path} is not UTF-8 text: {err}; save it as UTF-8") from None
    except PoolError as err:
        raise PoolError(f"{path}: {err}") from None
    except json.JSONDecodeError as err:
        raise PoolError(f"pool file {path} is not valid JSON: {err}") from None
    return parse_pool(raw, source=str(path))


def _reject_duplicate_keys(pairs: Sequence[tuple[str, object]]) -> dict:
    """``json`` hook that refuses a key given twice in one object (plain JSON keeps the last)."""
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise PoolError(f"key {key!r} appears more than once in the same JSON object")
        out[key] = value
    return out


def parse_pool(raw: Mapping, source: str = "<pool>") -> Pool:
    """Validate a pool given as a parsed JSON object (``load_pool`` reads the file)."""

    def fail(msg: str) -> PoolError:
        return PoolError(f"{source}: {msg}")

    if not isinstance(raw, Mapping):
        raise fail("the top level must be a JSON object with 'env' and 'templates'")
    templates_raw = raw.get("templates")
    if not isinstance(templates_raw, Mapping) or not templates_raw:
        raise fail("'templates' must be a non-empty object of template key -> entry")
    version = raw.get("format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise fail(f"format_version {version!r} is not supported; this code reads version {FORMAT_VERSION}")
    split = raw.get("split", DEFAULT_SPLIT)
    if (
        not isinstance(split, Mapping)
        or set(split) != set(SPLITS)
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in split.values())
        or abs(sum(split.values()) - 1.0) > 1e-6
        or min(split.values()) < 0
    ):
        raise fail(f"'split' must give non-negative fractions for {SPLITS} that sum to 1, got {split!r}")
    split = {name: float(split[name]) for name in SPLITS}
    templates = {}
    for key, entry in templates_raw.items():
        where = f"template {key!r}"
        if not isinstance(entry, Mapping):
            raise fail(f"{where}: entry must be an object with kind, template, paraphrases")
        kind = entry.get("kind")
        if kind not in KINDS:
            raise fail(f"{where}: unknown kind {kind!r}; use one of {KINDS}")
        template = entry.get("template")
        if not isinstance(template, str) or not template.strip():
            raise fail(f"{where}: 'template' must be a non-empty sentence")
        try:
            slots = slot_names(template)
        except ValueError as err:
            raise fail(f"{where}: {err}") from None
        paraphrases = entry.get("paraphrases")
        if not isinstance(paraphrases, list) or not paraphrases:
            raise fail(f"{where}: 'paraphrases' is empty; give at least 10 sentences")
        for i, sentence in enumerate(paraphrases):
            if not isinstance(sentence, str) or not sentence.strip():
                raise fail(f"{where}: paraphrase {i} is not a non-empty string")
            try:
                these = slot_names(sentence)
            except ValueError as err:
                raise fail(f"{where}: paraphrase {i}: {err}") from None
            if these != slots:
                raise fail(
                    f"{where}: paraphrase {i} {sentence!r} has slots {sorted(these)} but the "
                    f"template has {sorted(slots)}; every paraphrase must keep the template's slots"
                )
        if len(set(paraphrases)) != len(paraphrases):
            dup = next(s for s in paraphrases if paraphrases.count(s) > 1)
            raise fail(f"{where}: paraphrase {dup!r} appears more than once")
        bounds = split_bounds(len(paraphrases), split)
        empty = [name for name, (a, b) in bounds.items() if b <= a and split[name] > 0]
        if empty:
            raise fail(
                f"{where}: {len(paraphrases)} paraphrases leave the {empty} part(s) empty; "
                "add paraphrases"
            )
        templates[key] = Template(key, kind, template, tuple(paraphrases), slots, bounds)
    return Pool(str(raw.get("env", "")), source, split, templates)


def check_pool_fits(pool: Pool, env: str, reference: Pool) -> None:
    """Refuse a pool written for another environment, or one that lacks a template the
    environment uses (``reference``, its shipped pool, has every key it uses) or gives one another
    kind or other slots; raise ``PoolError`` naming the file, the key and the fix."""
    if pool.env and pool.env != env:
        raise PoolError(
            f"'env' is {pool.env!r}, not {env!r}, in pool {pool.path}: pass a pool written for {env} "
            f"(or set its 'env' field to {env!r})"
        )
    missing = [key for key in reference.templates if key not in pool.templates]
    if missing:
        raise PoolError(
            f"template key(s) {', '.join(repr(k) for k in missing)} that the {env} environment uses are "
            f"missing in pool {pool.path}: add them (the shipped pool {reference.path} has every key)"
        )
    for key, wanted in reference.templates.items():
        mine = pool.templates[key]
        if mine.kind != wanted.kind or mine.slots != wanted.slots:
            raise PoolError(
                f"template {key!r} is a {mine.kind} with slots {sorted(mine.slots)}, but the {env} environment "
                f"fills a {wanted.kind} with slots {sorted(wanted.slots)}, in pool {pool.path}: give it those"
            )


def realise(
    pool: Pool,
    hindsight: Feedback | None,
    foresight: Feedback | None,
    setting: str,
    rng: np.random.Generator,
    split: str = "train",
) -> tuple[str, str]:
    """Word one step's feedback for a language setting; returns the (hindsight, foresight) texts.

    A part the setting leaves out, or that the environment did not produce, is "". Join the two
    with ``join_parts`` for the default single-sentence H+F.
    """
    if setting not in SETTINGS:
        raise ValueError(f"unknown language setting {setting!r}; choose one of {SETTINGS}")
    if setting == "none":
        return "", ""
    mode, parts = setting.split("_")

    def word(feedback: Feedback | None) -> str:
        if feedback is None:
            return ""
        if mode == "template":
            return pool.template_text(feedback)
        return pool.sample_text(feedback, rng, split)

    hind = word(hindsight) if "h" in parts else ""
    fore = word(foresight) if "f" in parts else ""
    return hind, fore


def join_parts(hindsight: str, foresight: str) -> str:
    """The H+F text: the two sentences joined by a space (either may be empty)."""
    return " ".join(p for p in (hindsight, foresight) if p)
