"""The novelty catalogue: Table 3.1's exemplars and the environment novelties of Chapters 4-6.

A :class:`Novelty` is declarative: its name, its coordinates in the Chapter-3 ontology, a one-line description,
and the world property (a :class:`~otta_lib.novgrid.rules.Rule`) it changes from ``before`` to ``after``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from otta_lib.novgrid import rules

CATEGORIES = ("object", "action")
ARITIES = ("unary", "non-unary")
SOLUTION_CHANGES = ("barrier", "delta", "shortcut")


@dataclass(frozen=True)
class Novelty:
    """A change of one world property, from the source-task setting ``before`` to the target-task ``after``.

    ``category`` / ``arity`` / ``solution_change`` place it in the ontology of Section 3.1 (object|action ×
    unary|non-unary × barrier|delta|shortcut). ``exemplar`` is the Table 3.1 name it instantiates (the same as
    ``name`` except for the two directions of DoorLockToggle and the chapter-specific lava/crossing novelties).
    ``default_env`` is the base grid world it is registered on. ``change`` names the property and its two
    settings in the thesis's words (Table 3.1's "NumKeys=1 → NumKeys=2"; "lava: deadly → safe").
    """

    name: str
    category: str
    arity: str
    solution_change: str
    description: str
    rule: rules.Rule
    before: Any
    after: Any
    default_env: str
    exemplar: str | None = None
    change: str = ""

    def __post_init__(self):
        for field, value, allowed in (("category", self.category, CATEGORIES), ("arity", self.arity, ARITIES),
                                      ("solution_change", self.solution_change, SOLUTION_CHANGES)):
            if value not in allowed:
                raise ValueError(f"Novelty {self.name!r}: {field}={value!r} is not one of {allowed}")

    @property
    def changes(self) -> str:
        """What it changes: ``"grid generation"`` or ``"step semantics"``."""
        return "grid generation" if self.rule.kind == "grid" else "step semantics"

    def as_dict(self) -> dict:
        return {"name": self.name, "exemplar": self.exemplar or self.name, "category": self.category,
                "arity": self.arity, "solution_change": self.solution_change, "changes": self.changes,
                "before": _show(self.before), "after": _show(self.after), "default_env": self.default_env,
                "change": self.change, "description": self.description}


def _show(value):
    if isinstance(value, frozenset):
        return sorted(value)
    if isinstance(value, tuple):
        return list(value)
    return value


_NOVELTIES = (
    # ---- Table 3.1 exemplars
    Novelty("GoalLocationChange", "object", "unary", "delta",
            "The goal moves to the top-to-bottom mirror of its usual cell.",
            rules.GoalPosition(), "default", "mirrored", "DoorKey", change="goal: usual cell → mirrored cell"),
    Novelty("DoorLock", "object", "unary", "barrier",
            "DoorLockToggle unlocked -> locked: a door that was unlocked now needs its key.",
            rules.DoorLocked(), False, True, "DoorKey", exemplar="DoorLockToggle",
            change="door: unlocked → locked"),
    Novelty("DoorUnlock", "object", "unary", "shortcut",
            "DoorLockToggle locked -> unlocked: a door that needed a key now opens without one.",
            rules.DoorLocked(), True, False, "DoorKey", exemplar="DoorLockToggle",
            change="door: locked → unlocked"),
    Novelty("DoorKeyChange", "object", "non-unary", "delta",
            "The key that opens the door changes from the yellow one to the blue one.",
            rules.DoorKeyColor(), "yellow", "blue", "TwoKeyDoorKey",
            change="door's key: yellow → blue"),
    Novelty("DoorNumKeys", "object", "non-unary", "barrier",
            "The door needs two keys instead of one (a second key is placed on the agent's side).",
            rules.DoorKeysRequired(), 1, 2, "DoorKey", change="NumKeys=1 → NumKeys=2"),
    Novelty("ImperviousToLava", "object", "non-unary", "shortcut",
            "Lava no longer ends the episode: the agent can walk through it.",
            rules.LavaTerminal(), True, False, "LavaMaze", change="lava: deadly → safe"),
    Novelty("ActionRepetition", "action", "unary", "barrier",
            "Pickup must be commanded twice in a row (PickCommands 1 -> 2).",
            rules.PickupCommands(), 1, 2, "DoorKey", change="PickCommands=1 → PickCommands=2"),
    Novelty("ColorRestriction", "action", "unary", "delta",
            "Only yellow objects can be picked up or toggled, then only blue ones (doors follow their lock).",
            rules.InteractableColors(), frozenset({"yellow"}), frozenset({"blue"}), "TwoKeyDoorKeyEither",
            change="YellowOnly → BlueOnly"),
    Novelty("ActionRadius", "action", "unary", "shortcut",
            "Pickup reaches two cells ahead instead of one (PickDistance 1 -> 2).",
            rules.PickupRadius(), 1, 2, "DoorKey", change="PickDistance=1 → PickDistance=2"),
    Novelty("TransitionDeterminism", "action", "non-unary", "barrier",
            "Actions become stochastic: with probability 0.2 another action happens instead.",
            rules.ActionNoise(), 0.0, 0.2, "DoorKey", change="Deterministic → Stochastic (p=0.2)"),
    Novelty("Burdening", "action", "non-unary", "delta",
            "Forward moves two cells with empty hands but only every second forward moves while carrying.",
            rules.Burden(), (1, 1), (2, 2), "DoorKey",
            change="forward: 1 cell always → 2 cells empty-handed, every 2nd step carrying"),
    Novelty("ForwardMovementSpeed", "action", "non-unary", "shortcut",
            "One forward command moves two cells (ForwardStep 1 -> 2).",
            rules.ForwardCells(), 1, 2, "DoorKey", change="ForwardStep=1 → ForwardStep=2"),
    # ---- the environment novelties of Chapters 4-6
    Novelty("LavaProof", "object", "non-unary", "shortcut",
            "Lava turns from a terminal state into safe floor, opening a shorter path (Chapters 4, 6).",
            rules.LavaTerminal(), True, False, "LavaShortcutMaze", exemplar="ImperviousToLava",
            change="lava: deadly → safe"),
    Novelty("LavaHurts", "object", "non-unary", "barrier",
            "Lava turns from safe floor into a terminal state, closing the shorter path (Chapter 6).",
            rules.LavaTerminal(), False, True, "LavaShortcutMaze", exemplar="ImperviousToLava",
            change="lava: safe → deadly"),
    Novelty("LavaNotSafe", "object", "non-unary", "barrier",
            "Chapter 4's name for LavaHurts on LavaMaze: safe lava becomes terminal.",
            rules.LavaTerminal(), False, True, "LavaMaze", exemplar="ImperviousToLava",
            change="lava: safe → deadly"),
    Novelty("CrossingBarrier", "object", "unary", "barrier",
            "SimpleCrossing's safe, impassable walls become terminal lava (Chapters 4, 5).",
            rules.InteriorWallsAreLava(), False, True, "SimpleCrossing",
            change="inner walls: wall → lava"),
)

NOVELTIES: dict[str, Novelty] = {n.name: n for n in _NOVELTIES}
EXEMPLARS: tuple[str, ...] = tuple(dict.fromkeys(n.exemplar or n.name for n in _NOVELTIES[:12]))


def get_novelty(name_or_novelty) -> Novelty:
    """Look a novelty up by name (a :class:`Novelty` passes through); unknown names list the allowed ones."""
    if isinstance(name_or_novelty, Novelty):
        return name_or_novelty
    try:
        return NOVELTIES[name_or_novelty]
    except (KeyError, TypeError):
        raise ValueError(f"unknown novelty {name_or_novelty!r}; allowed: {sorted(NOVELTIES)}") from None
