"""ALFWorld's expert: the game's hand-coded TextWorld agent, one step at a time (the perturbed expert
that collects the data is in ``perturbed.py``)."""
from __future__ import annotations

import random
from pathlib import Path
from typing import Sequence


class HandCodedExpert:
    """ALFWorld's hand-coded TextWorld expert, driven one step at a time.

    It keeps its own picture of the world and is told every command actually taken, so after a
    perturbed step it plans from where the agent really is. Its random choices (which of several
    matching objects to take, how to get unstuck) come from its own seeded ``random.Random``,
    swapped into the alfworld module for the length of each call (the module uses the global one).
    Where it proposes a command the game does not admit, it says "look", as ALFWorld's wrapper does.
    ``max_steps`` is the agent's own step budget (the environment gives it 10 episode caps).
    """

    def __init__(self, game_file: Path, seed: int, max_steps: int):
        from alfworld.agents.expert import HandCodedTWAgent  # optional heavy dependency (alfworld)

        self._agent = HandCodedTWAgent(max_steps=max_steps)
        self._agent.reset(str(game_file))
        self._random = random.Random(seed)
        self.failed = False

    def _call(self, method, *args):
        import alfworld.agents.expert.handcoded_expert as module  # optional heavy dependency (alfworld)

        saved, module.random = module.random, self._random
        try:
            return method(*args)
        finally:
            module.random = saved

    def first(self, state) -> str:
        self._call(self._agent.observe, state["feedback"])
        return _fallback(state["admissible_commands"])  # ALFWorld's expert always opens with "look"

    def next(self, state, last_command: str) -> str:
        from alfworld.agents.expert import HandCodedAgentFailed, HandCodedAgentTimeout  # optional heavy dependency

        try:
            command = self._call(self._agent.act, state, 0, state["won"], last_command)
        except (HandCodedAgentFailed, HandCodedAgentTimeout, IndexError, KeyError):
            # The heuristics ran out of sub-goals or looked up a receptacle they never saw.
            self.failed, command = True, None
        if command not in state["admissible_commands"]:
            command = _fallback(state["admissible_commands"])
        return command


def _fallback(admissible: Sequence[str]) -> str:
    return "look" if "look" in admissible else admissible[0]
