"""Exact-result speed-ups for TextWorld's PDDL games, installed when an ``AlfworldEnv`` is made.

Profiling textworld 1.7 on ALFWorld games showed the time going into work that is repeated with
the same inputs, so we cache it (results are unchanged; ``tests/test_alfworld_env.py`` plays the
same commands with and without these and compares every observation, command list and fact):

- ``fast_downward.pddl2sas``: the PDDL -> SAS translation, redone twice on every load and every
  ``reset`` of a game (85% of their 1-8 s). Cached per (domain, problem) in memory (least recently
  used out first) and on disk (``<cache>/translations/``, a compressed pickle of ~0.2 MB per game
  that loads in ~20 ms), so other processes and later runs skip it too.
- ``textgen._parse_and_convert``: the grammar's text templates, re-parsed by TatSu for every
  admissible command at every step. Cached per template text; a deep copy is handed out, since
  the callers set contexts on the symbols they get.
- ``textgen.Symbol.copy``: deep-copied the symbol's whole context (the game state) only to replace
  it on the next line; now the context is left out of the copy.
- ``Rule.parse_conjunctive_query``: the grammar's conditions, re-parsed per command per step;
  cached per text (the Rule is only read).
- ``textgen.copy_context``: deep-copied a context's variables (the game's entity infos) and
  mapping (logic variables) for every symbol derived, 46% of the time of ALFWorld's rollouts
  after the caches above (cProfile of 4 games, ``copy.deepcopy`` under ``copy_context``); only
  the two dicts are ever changed (``textgen.query`` adds to them), their values are only read,
  so the dicts are now copied and their values shared.

- the copies of parsed templates (above, and of a grammar rule's right-hand side in
  ``ContextSensitiveGrammar.replace``): ``copy.deepcopy`` of the symbol trees, 10% of an ALFWorld
  step after the caches above (cProfile, benchmarks/README.md part H); now a copy that knows the
  tree: each symbol and the symbols it holds are copied, their strings shared (immutable), their
  contexts copied as deepcopy did.
- ``BasePolicy.remove_num_ids`` of ALFWorld's hand-coded expert: strips the digits of every fact
  and admissible command at every step, character by character (11% of a step); now memoised
  per string (it is a pure function of it).
- ``sorted`` in ``textworld.logic``: its queries sort the facts of a signature for every
  condition of every template at every step, by Python-level ``__lt__`` calls (about a third of
  what is left); a list of Propositions is now sorted by ``proposition_key``, the same order.
- ``PddlEnv._get_human_readable_fact``: a new Proposition for every fact at every step (13% of a
  step in py-spy); now memoised per fact for the loaded game's entity infos (Propositions are
  immutable). textgen's ``check_flag`` (its debug switches, an ``os.environ`` read for every
  symbol derived, 4%) is read once per flag.

Together: ``reset`` of a game already seen ~10x faster, ``step`` ~3x faster, and the last five
1.5x more (benchmarks/README.md part H). Set the environment
variable ``LTDT_ALFWORLD_SPEEDUPS=0`` to run textworld unmodified.
"""
from __future__ import annotations

import copy
import functools
import hashlib
import os
import pickle
import zlib

_installed = False
# Each in-memory entry holds one translation (about 1.5 MB; a game has two): 256 entries = 128 games.
TRANSLATION_CACHE_SIZE = int(os.environ.get("LTDT_ALFWORLD_TRANSLATION_CACHE", "256"))


def _version(distribution: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "unknown"


def proposition_key(prop) -> tuple:
    """A sort key that orders textworld Propositions exactly as they order themselves:
    ``Proposition.__lt__`` compares (name, arguments), and a Variable compares (name, type)."""
    return prop.name, tuple((var.name, var.type) for var in prop.arguments)


def enabled() -> bool:
    return os.environ.get("LTDT_ALFWORLD_SPEEDUPS", "1") not in ("0", "false", "no")


def install() -> bool:
    """Install the caches once per process (unless disabled); returns whether they are active."""
    global _installed
    if _installed or not enabled():
        return _installed
    import fast_downward
    import textworld.envs.pddl.textgen as textgen
    from textworld.logic import Rule

    from envs.alfworld import data

    translate = fast_downward.pddl2sas
    versions = f"textworld-{_version('textworld')}/fast-downward-{_version('fast_downward_textworld')}"

    @functools.lru_cache(maxsize=TRANSLATION_CACHE_SIZE)
    def cached_translate(domain, problem, verbose=False, optimize=False):
        key = hashlib.sha1("\0".join([versions, str(optimize), domain, problem]).encode()).hexdigest()
        path = data.cache_dir() / "translations" / f"{key}.pkl.z"
        try:
            return pickle.loads(zlib.decompress(path.read_bytes()))  # our own cache folder
        except (FileNotFoundError, zlib.error, pickle.UnpicklingError, EOFError):
            pass
        result = translate(domain, problem, verbose=verbose, optimize=optimize)
        path.parent.mkdir(parents=True, exist_ok=True)
        scratch = path.with_suffix(f".tmp{os.getpid()}")
        scratch.write_bytes(zlib.compress(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL), 1))
        os.replace(scratch, path)  # atomic: parallel workers never read half a file
        return result

    def pddl2sas(domain, problem, verbose=False, optimize=False):
        return cached_translate(domain, problem, verbose, optimize)

    parse_and_convert = textgen._parse_and_convert
    parsed: dict = {}

    def copy_symbols(tree):
        """``copy.deepcopy`` of a parsed template (a list of symbols, or one), by its structure: a
        symbol's nested symbols (a list's item, a condition's expression) are copied with it."""
        if isinstance(tree, list):
            return [copy_symbols(item) for item in tree]
        if not isinstance(tree, textgen.Symbol):
            return copy.deepcopy(tree)
        new = object.__new__(type(tree))
        new.__dict__ = {name: value if isinstance(value, str) else copy_symbols(value)  # strings shared,
                        for name, value in tree.__dict__.items()}  # as deepcopy shares them
        return new

    def symbol_copy(self, context):
        saved, self.context = self.context, {}
        try:
            new = copy_symbols(self)
        finally:
            self.context = saved
        new.context = textgen.copy_context(context)
        return new

    def copy_context(context):
        return {"state": context["state"], "facts": context["facts"], "variables": dict(context["variables"]),
                "mapping": dict(context["mapping"]), "entity_infos": context["entity_infos"]}

    parse_query = Rule.__dict__["parse_conjunctive_query"].__func__
    queries: dict = {}

    def cached_parse_query(cls, expr):
        if expr not in queries:
            queries[expr] = parse_query(cls, expr)
        return queries[expr]

    def cached_parse_and_convert(text, *args, **kwargs):
        key = (text, args, tuple(sorted(kwargs.items())))
        if key not in parsed:
            parsed[key] = parse_and_convert(text, *args, **kwargs)
        return copy_symbols(parsed[key])

    grammar_module_deepcopy = textgen.deepcopy

    def grammar_deepcopy(value, memo=None):
        # textgen's own deepcopy calls: a rule's right-hand side (a list of symbols) in replace()
        if memo is None and isinstance(value, list) and all(isinstance(v, textgen.Symbol) for v in value):
            return copy_symbols(value)
        return grammar_module_deepcopy(value, memo)

    from alfworld.agents.expert.handcoded_expert import BasePolicy

    strip_digits = BasePolicy.remove_num_ids

    @functools.lru_cache(maxsize=1 << 17)
    def remove_num_ids(text):
        return strip_digits(None, text)

    from textworld.envs.pddl.pddl import PddlEnv

    readable_fact = PddlEnv._get_human_readable_fact

    def cached_readable_fact(self, fact):
        # a pure function of the fact and the game's entity infos (made anew when a game loads)
        entity_infos, known = self.__dict__.get("_ltdt_readable_facts", (None, None))
        if entity_infos is not self._entity_infos:
            entity_infos, known = self._entity_infos, {}
            self._ltdt_readable_facts = (entity_infos, known)
        if fact not in known:
            known[fact] = readable_fact(self, fact)
        return known[fact]

    flag = functools.lru_cache(maxsize=None)(textgen.check_flag)  # debug flags, read per symbol derived

    import builtins

    import textworld.logic as logic

    def logic_sorted(iterable, *, key=None, reverse=False):
        # textworld.logic's own sorted(): the facts of a signature, for every query of every
        # template at every step; sorted by a key here instead of by Python-level comparisons
        items = list(iterable)
        if key is None and all(type(item) is logic.Proposition for item in items):
            key = proposition_key
        return builtins.sorted(items, key=key, reverse=reverse)

    fast_downward.pddl2sas = pddl2sas
    PddlEnv._get_human_readable_fact = cached_readable_fact
    textgen.check_flag = flag
    logic.sorted = logic_sorted
    textgen._parse_and_convert = cached_parse_and_convert
    textgen.deepcopy = grammar_deepcopy
    BasePolicy.remove_num_ids = lambda self, text: remove_num_ids(text)
    textgen.Symbol.copy = symbol_copy
    textgen.copy_context = copy_context
    Rule.parse_conjunctive_query = classmethod(cached_parse_query)
    _installed = True
    return True
