"""The Messenger manual: our own description sentences, assembled the way the original game does.

The manual is the episode's task description (the model's task token). Each sentence describes
one entity in one role (enemy, message, goal) with its movement (chaser, fleeing, immovable) or
without it (``unknown``). The sentence bank below is ours (the original's crowd-written corpus is
not used): 10 sentence patterns per (role, movement) with an ``{entity}`` slot, filled with one of
a few names per entity, so every (entity, role, movement) has several wordings. The patterns of
each (role, movement) are split 80/10/10 into train / validation / test parts by index, like the
feedback pools (``envs.pools.split_bounds``).

Assembly (env_rules A.9), with the task-order sentence in front:
* stage 3, ``ltdt`` (the paper's code): enemy, message, goal, then the message's and the goal's
  entities described as enemies with their decoys' movements, in this fixed order;
* stage 3, ``upstream``: those five plus a distractor (the enemy's entity in a role it does not
  play, with a movement it does not have), shuffled;
* stage 2: one sentence per role, leaving out the movement with probability 0.15, shuffled;
* stage 1: one sentence per role, immovable or movement-free, shuffled.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from envs.pools import DEFAULT_SPLIT, split_bounds
from envs.messenger.engine import MOVEMENT_NAMES

ROLES = ("enemy", "message", "goal")
MOVEMENTS = ("chaser", "fleeing", "immovable", "unknown")

# The task-order sentence: the only text that tells the two task orders apart.
TASK_SENTENCES = {
    "message_first": "Pick up the message first, then bring it to the goal.",
    "goal_first": "Visit the goal first, then bring it to the message.",
}

# Names a sentence may use for each entity.
ENTITY_WORDS = {
    "airplane": ("airplane", "plane", "jet", "aircraft"),
    "mage": ("mage", "wizard", "sorcerer", "magician"),
    "dog": ("dog", "hound", "puppy", "canine"),
    "bird": ("bird", "songbird", "little bird"),
    "fish": ("fish", "little fish", "swimming fish"),
    "scientist": ("scientist", "researcher", "professor"),
    "thief": ("thief", "robber", "burglar", "crook"),
    "ship": ("ship", "boat", "vessel"),
    "ball": ("ball", "sphere", "orb"),
    "robot": ("robot", "android", "droid", "machine"),
    "queen": ("queen", "monarch", "ruler"),
    "sword": ("sword", "blade", "saber"),
}

SENTENCES: Mapping[tuple[str, str], tuple[str, ...]] = {
    ("enemy", "chaser"): (
        "The {entity} is hunting you, and touching it means death.",
        "Watch out for the {entity}: it will chase you down and kill you.",
        "The {entity} comes straight for you and is deadly on contact.",
        "A deadly {entity} follows you wherever you go.",
        "Run from the {entity}; it pursues you and one touch is fatal.",
        "The {entity} is an enemy that keeps closing in on you.",
        "Never let the pursuing {entity} reach you, since it is lethal.",
        "The {entity} is a killer that tracks your every move.",
        "Beware the {entity}, which approaches relentlessly and ends the game if it catches you.",
        "The {entity} wants you dead and moves toward you at every turn.",
    ),
    ("enemy", "fleeing"): (
        "The {entity} is dangerous to touch, though it tries to get away from you.",
        "Stay away from the {entity}; it runs off when you come near but is still deadly.",
        "The fleeing {entity} is an enemy, so do not corner it.",
        "The {entity} keeps its distance from you, and contact with it kills you.",
        "Although the {entity} avoids you, bumping into it is fatal.",
        "The {entity} is a timid foe that backs away, yet it is lethal to reach.",
        "Do not chase the {entity}: it moves away from you and touching it ends your run.",
        "The {entity} is an enemy that retreats whenever you approach.",
        "Contact with the {entity} is deadly, even though it flees from you.",
        "The {entity} scurries away from you, but it is a deadly enemy.",
    ),
    ("enemy", "immovable"): (
        "The {entity} never moves, but touching it kills you.",
        "Keep clear of the {entity}; it stays in one spot and is deadly.",
        "The {entity} is a stationary enemy.",
        "Do not walk into the {entity}, which sits still and is lethal.",
        "The {entity} holds its position, and contact with it is fatal.",
        "The motionless {entity} is an enemy to avoid.",
        "The {entity} is fixed in place and dangerous to touch.",
        "The {entity} does not budge; steer around it, as it is deadly.",
        "Touching the unmoving {entity} will end the game.",
        "The {entity} is a deadly obstacle that stays where it is.",
    ),
    ("enemy", "unknown"): (
        "The {entity} is an enemy.",
        "Avoid the {entity} at all costs; it is deadly.",
        "The {entity} is hostile, and touching it kills you.",
        "Do not let the {entity} touch you.",
        "The {entity} is a dangerous foe.",
        "Contact with the {entity} is fatal.",
        "The {entity} is out to get you.",
        "Steer clear of the {entity}, which is lethal.",
        "The {entity} will kill you if you run into it.",
        "Treat the {entity} as a deadly threat.",
    ),
    ("message", "chaser"): (
        "The {entity} carries the message and comes toward you.",
        "The message is held by the {entity}, which moves in your direction.",
        "The {entity} has the secret document and approaches you.",
        "Grab the message from the {entity}; it walks right up to you.",
        "The {entity} is bringing you the message.",
        "The approaching {entity} holds the message you need.",
        "The {entity}, who has the message, keeps heading your way.",
        "Meet the {entity} to collect the message; it is coming to you.",
        "The {entity} follows you around and holds the important message.",
        "The message is with the {entity}, which will move closer to you.",
    ),
    ("message", "fleeing"): (
        "The {entity} has the message, but it runs away from you.",
        "Catch the fleeing {entity} to get the message.",
        "The {entity} holds the message and tries to avoid you.",
        "The message is carried by the {entity}, which keeps moving away.",
        "The {entity} is holding the secret message and flees when you come close.",
        "You must corner the {entity}, since it has the message and runs from you.",
        "The elusive {entity} is the one with the message.",
        "The {entity} retreats from you while carrying the message.",
        "Chase down the {entity}; it has the message you need.",
        "The {entity} owns the message and does its best to escape you.",
    ),
    ("message", "immovable"): (
        "The {entity} has the message and stays in one place.",
        "The message is with the stationary {entity}.",
        "Go to the {entity} to pick up the message; it does not move.",
        "The {entity} holds the message and never moves.",
        "The motionless {entity} is carrying the message.",
        "The message waits with the {entity}, which stays put.",
        "The {entity} sits still and keeps the secret message.",
        "Pick up the message from the {entity}; it is fixed in place.",
        "The unmoving {entity} holds the important document.",
        "The {entity}, who never budges, has the message.",
    ),
    ("message", "unknown"): (
        "The {entity} has the message.",
        "The message is with the {entity}.",
        "Get the message from the {entity}.",
        "The {entity} holds the secret document.",
        "The {entity} is carrying the message you need.",
        "You can find the message on the {entity}.",
        "The {entity} is the one who holds the message.",
        "Collect the message by reaching the {entity}.",
        "The important message belongs to the {entity}.",
        "Touch the {entity} to pick up the message.",
    ),
    ("goal", "chaser"): (
        "The {entity} is the goal, and it moves toward you.",
        "Deliver the message to the {entity}, which approaches you.",
        "The {entity} is waiting for the message and comes your way.",
        "The approaching {entity} is where the message must go.",
        "The {entity} wants the message and keeps heading toward you.",
        "Bring the message to the {entity}; it will come closer to you.",
        "The goal is the {entity}, which follows you.",
        "The {entity} is the recipient, and it walks up to you.",
        "The {entity} moves in on you and is the one to receive the message.",
        "Take the message to the {entity}, who is coming toward you.",
    ),
    ("goal", "fleeing"): (
        "The {entity} is the goal, but it runs away from you.",
        "Deliver the message to the fleeing {entity}.",
        "The {entity} awaits the message yet keeps moving away from you.",
        "Catch the {entity} to hand over the message; it flees.",
        "The elusive {entity} is the recipient of the message.",
        "The {entity} retreats from you, and it is where the message goes.",
        "The goal is the {entity}, which tries to escape you.",
        "Chase the {entity} down to deliver the message.",
        "The {entity} wants the message but backs away whenever you approach.",
        "Bring the message to the {entity}, even though it avoids you.",
    ),
    ("goal", "immovable"): (
        "The {entity} is the goal and stays in one place.",
        "Deliver the message to the stationary {entity}.",
        "The {entity} does not move and is waiting for the message.",
        "The motionless {entity} is the recipient.",
        "Bring the message to the {entity}, which never moves.",
        "The goal is the {entity}, fixed in place.",
        "The {entity} sits still, waiting for your delivery.",
        "Take the message to the unmoving {entity}.",
        "The {entity} stays put and should receive the message.",
        "The {entity}, who never budges, is where the message belongs.",
    ),
    ("goal", "unknown"): (
        "The {entity} is the goal.",
        "Deliver the message to the {entity}.",
        "The {entity} is waiting for the message.",
        "The message must reach the {entity}.",
        "The {entity} is the recipient.",
        "Bring the message to the {entity}.",
        "The {entity} is where the message should go.",
        "Hand the message to the {entity}.",
        "The {entity} needs to receive the message.",
        "Your delivery target is the {entity}.",
    ),
}


_BOUNDS = {key: split_bounds(len(patterns), DEFAULT_SPLIT) for key, patterns in SENTENCES.items()}


def describe(entity: str, role: str, movement: str, rng: np.random.Generator,
             split: str = "train") -> str:
    """One sentence describing ``entity`` in ``role`` with ``movement``, from ``split``'s part."""
    if (role, movement) not in SENTENCES:
        raise ValueError(f"no sentences for role {role!r} with movement {movement!r}; roles are "
                         f"{ROLES} and movements {MOVEMENTS}")
    if entity not in ENTITY_WORDS:
        raise ValueError(f"unknown entity {entity!r}; choose one of {sorted(ENTITY_WORDS)}")
    patterns = SENTENCES[(role, movement)]
    start, stop = _BOUNDS[(role, movement)][split]
    pattern = patterns[start + int(rng.integers(stop - start))]
    words = ENTITY_WORDS[entity]
    return pattern.format(entity=words[int(rng.integers(len(words)))])


def build_manual(stage: int, style: str, game: Sequence[str], movement: Sequence[int],
                 task_order: str, rng: np.random.Generator, split: str = "train",
                 task_sentence: bool = True, unknown_probability: float = 0.15) -> str:
    """The manual for one episode, as one string (sentences joined by spaces).

    Args:
      stage: 1, 2 or 3.
      style: stage 3 only: ``ltdt`` (fixed order, no distractor) or ``upstream``.
      game: the (enemy, message, goal) entity names.
      movement: movement type id per NPC slot (engine order: enemy, message, goal, decoys).
      task_order: ``message_first`` or ``goal_first``; picks the task sentence.
      rng: draws the wordings (and the order, where it is shuffled).
      split: the part of the sentence bank to use.
    """
    kinds = [MOVEMENT_NAMES[m] for m in movement]
    enemy, message, goal = game
    if stage == 3:
        parts = [(enemy, "enemy", kinds[0]), (message, "message", kinds[1]),
                 (goal, "goal", kinds[2]), (message, "enemy", kinds[3]), (goal, "enemy", kinds[4])]
        if style == "upstream":
            # The distractor: the enemy's entity in a role it does not play, moving in a way it
            # does not move; it describes no sprite on the board.
            role = ("message", "goal")[int(rng.integers(2))]
            other = [k for k in ("chaser", "fleeing", "immovable") if k != kinds[0]]
            parts.append((enemy, role, other[int(rng.integers(len(other)))]))
            parts = [parts[i] for i in rng.permutation(len(parts))]
    else:
        parts = []
        for name, role, kind in zip(game, ROLES, kinds[:3]):
            if stage == 1:
                kind = ("immovable", "unknown")[int(rng.integers(2))]
            elif rng.random() < unknown_probability:
                kind = "unknown"
            parts.append((name, role, kind))
        parts = [parts[i] for i in rng.permutation(len(parts))]
    sentences = [describe(name, role, kind, rng, split) for name, role, kind in parts]
    if task_sentence:
        sentences.insert(0, TASK_SENTENCES[task_order])
    return " ".join(sentences)
