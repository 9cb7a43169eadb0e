"""Environment registry: name -> the ``EnvSpec`` of ``envs.<name>`` (imported lazily, so that
using one environment never imports another's simulator)."""
from __future__ import annotations

import importlib

from envs.base import EnvSpec

KNOWN_ENVS = ("toy", "messenger", "homegrid", "metaworld", "alfworld")


def get_spec(name: str) -> EnvSpec:
    """The ``EnvSpec`` named ``name``; an unknown name lists the known ones."""
    if name not in KNOWN_ENVS:
        raise ValueError(f"unknown environment {name!r}; known environments: {', '.join(KNOWN_ENVS)}")
    return importlib.import_module(f"envs.{name}").SPEC
