"""Environment registry: name -> the module whose ``SPEC`` describes it (imported lazily, so that
using one environment never imports another's simulator).

``KNOWN_ENVS`` is the one mapping every command reads its ``--env`` names from; ``register`` adds
an environment of your own to it in place (docs/new_environment.md)."""
from __future__ import annotations

import importlib

from envs.base import EnvSpec

KNOWN_ENVS: dict[str, str] = {name: f"envs.{name}"
                              for name in ("toy", "messenger", "homegrid", "metaworld", "alfworld")}


def register(name: str, module: str) -> None:
    """Make ``get_spec(name)`` return ``importlib.import_module(module).SPEC``.

    Registering the same name and module again is harmless (a spawned worker process that imports
    the registering script does it again); a name taken by another module is an error."""
    if KNOWN_ENVS.get(name, module) != module:
        raise ValueError(f"environment name {name!r} is taken by {KNOWN_ENVS[name]}; register {module} under another name")
    KNOWN_ENVS[name] = module


def get_spec(name: str) -> EnvSpec:
    """The ``EnvSpec`` named ``name``; an unknown name lists the known ones."""
    if name not in KNOWN_ENVS:
        raise ValueError(f"unknown environment {name!r}; known environments: {', '.join(KNOWN_ENVS)}")
    return importlib.import_module(KNOWN_ENVS[name]).SPEC
