"""Declarative physics novelties: which MJCF element and attribute each one edits, and its value in every phase.

A :class:`PhysicsNovelty` is data, not behaviour: a name, the dm_control domain and default task it applies to,
the :class:`MjcfEdit` that writes a value into the model's XML, and one value per phase (``values[0]`` is the
source task, ``values[k]`` the task after ``k`` injections). Sequences such as ``0.225 -> 0.3 -> 0.175`` are the
same novelty with three values; :meth:`PhysicsNovelty.with_values` makes one.

The edits work on an ``lxml`` tree of the suite's own XML, so the stock model is the starting point and only
the attributes named here change.
"""

from __future__ import annotations

import dataclasses
import numbers
from dataclasses import dataclass
from typing import Protocol, Sequence

from lxml import etree


def _find(root, element: str, name: str):
    found = root.find(f".//{element}[@name='{name}']")
    if found is None:
        raise ValueError(f"MJCF has no <{element} name={name!r}>")
    return found


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def _text(values: Sequence[float]) -> str:
    return " ".join(repr(float(v)) for v in values)


class MjcfEdit(Protocol):
    """Writes one physical quantity into an MJCF tree. ``element``/``names``/``attribute`` say what it touches."""

    element: str
    names: tuple[str, ...]
    attribute: str

    def apply(self, root, value: float) -> None: ...


@dataclass(frozen=True)
class WalkerThighLength:
    """Walker thigh length, as the thesis counts it: the thigh capsule's half-length ``size[1]`` (stock 0.225).

    In ``walker.xml`` a thigh is a capsule centred at ``pos=(0,0,-L)`` with ``size="0.05 L"``, so it spans the
    hip (z=0) to the knee (z=-2L). To keep the leg attached, the knee-side body (``*_leg``) moves down by the
    change of the segment, ``2*(L-L0)``; the torso starts that much higher, so the standing walker is not
    spawned with its feet through the floor.
    """

    element: str = "geom"
    names: tuple[str, ...] = ("right_thigh", "left_thigh")
    attribute: str = "size[1] (capsule half-length; pos and child body pos follow)"

    def apply(self, root, value: float) -> None:
        if value <= 0:
            raise ValueError(f"thigh length must be positive, got {value!r}")
        shifts = set()
        for side in ("right", "left"):
            thigh = _find(root, "geom", f"{side}_thigh")
            radius, stock = _floats(thigh.get("size"))
            x, y, _ = _floats(thigh.get("pos"))
            thigh.set("size", _text([radius, value]))
            thigh.set("pos", _text([x, y, -value]))
            leg = _find(root, "body", f"{side}_leg")
            lx, ly, lz = _floats(leg.get("pos"))
            leg.set("pos", _text([lx, ly, lz - 2 * (value - stock)]))
            shifts.add(2 * (value - stock))
        if len(shifts) != 1:  # both legs must start from the same stock length, or the walker is asymmetric
            raise ValueError(f"walker thighs differ in the stock model: shifts {sorted(shifts)}")
        torso = _find(root, "body", "torso")
        tx, ty, tz = _floats(torso.get("pos"))
        torso.set("pos", _text([tx, ty, tz + shifts.pop()]))


@dataclass(frozen=True)
class GeomDensity:
    """Density of the named geoms (kg/m^3); their mass follows, since MuJoCo computes mass = density * volume."""

    names: tuple[str, ...]
    element: str = "geom"
    attribute: str = "density"

    def apply(self, root, value: float) -> None:
        if value <= 0:
            raise ValueError(f"density must be positive, got {value!r}")
        for name in self.names:
            geom = _find(root, "geom", name)
            if geom.get("mass") is not None:  # an explicit mass would silently override the density
                raise ValueError(f"geom {name!r} sets mass explicitly; a density edit would have no effect")
            geom.set("density", _text([value]))


@dataclass(frozen=True)
class CartpolePoleLength:
    """Cartpole pole length: the pole capsule's ``fromto`` becomes ``0 0 0 0 0 L`` (stock: 1, from its class).

    The pole's mass stays the suite's fixed ``mass=".1"``: a longer pole has the same mass, its centre of mass
    further from the hinge and more inertia. Contacts are disabled in cartpole, so the floor is only scenery;
    it is lowered the way the suite's multi-pole models do it, so a hanging pole is not drawn through it.
    """

    element: str = "geom"
    names: tuple[str, ...] = ("pole_1",)
    attribute: str = "fromto"

    def apply(self, root, value: float) -> None:
        if value <= 0:
            raise ValueError(f"pole length must be positive, got {value!r}")
        _find(root, "geom", "pole_1").set("fromto", _text([0, 0, 0, 0, 0, value]))
        floor = _find(root, "geom", "floor")
        x, y, _ = _floats(floor.get("pos"))
        floor.set("pos", _text([x, y, 1 - value - 0.05]))


@dataclass(frozen=True)
class PhysicsNovelty:
    """One physics novelty: a domain, the edit it makes, and the value of the edited quantity in each phase.

    Ontology coordinates (the thesis's novelty ontology): ``category="object"`` because a property of a body in
    the world changes (a limb, the torso, the pole), not the agent's actions, observations or goal;
    ``arity="unary"`` because one object's own property changes, not a relation between objects;
    ``solution_change="delta"`` because the task and its reward stay the same and the old gait / swing-up is
    still roughly right -- the optimal policy moves by a delta rather than needing a different solution.
    """

    name: str
    domain: str
    default_task: str
    edit: MjcfEdit
    values: tuple[float, ...]
    description: str = ""
    category: str = "object"
    arity: str = "unary"
    solution_change: str = "delta"

    def __post_init__(self):
        if len(self.values) < 2:
            raise ValueError(f"novelty {self.name!r} needs a value per phase (at least 2), got {self.values!r}")
        for value in self.values:
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not value > 0:
                raise ValueError(f"novelty {self.name!r}: values must be positive numbers, got {self.values!r}")
        object.__setattr__(self, "values", tuple(float(v) for v in self.values))

    @property
    def num_novelties(self) -> int:
        return len(self.values) - 1

    def with_values(self, *values: float) -> "PhysicsNovelty":
        """The same novelty with another per-phase sequence, e.g. ``with_values(0.225, 0.3, 0.175)``."""
        return dataclasses.replace(self, values=tuple(values))

    def edited_xml(self, xml, value: float) -> bytes:
        """``xml`` (the stock model, str or bytes) with this novelty's quantity set to ``value``."""
        root = etree.fromstring(xml.encode() if isinstance(xml, str) else xml, etree.XMLParser(remove_blank_text=True))
        self.edit.apply(root, value)
        return etree.tostring(root, pretty_print=True)


def _walker(name: str, values, description: str) -> PhysicsNovelty:
    return PhysicsNovelty(name, "walker", "walk", WalkerThighLength(), values, description)


def _quadruped(name: str, values, description: str) -> PhysicsNovelty:
    return PhysicsNovelty(name, "quadruped", "walk", GeomDensity(names=("torso",)), values, description)


def _cartpole(name: str, values, description: str, task: str = "swingup") -> PhysicsNovelty:
    return PhysicsNovelty(name, "cartpole", task, CartpolePoleLength(), values, description)


# The thesis's chapter-5 pairs (0.175 <-> 0.3) plus the stock-length variants of ThighIncrease/Decrease.
NOVELTIES: dict[str, PhysicsNovelty] = {
    n.name: n
    for n in (
        _walker("WalkerThighIncrease", (0.175, 0.3), "walker thigh length 0.175 -> 0.3"),
        _walker("WalkerThighDecrease", (0.3, 0.175), "walker thigh length 0.3 -> 0.175"),
        _walker("WalkerThighIncreaseFromStock", (0.225, 0.3), "walker thigh length 0.225 (stock) -> 0.3"),
        _walker("WalkerThighDecreaseFromStock", (0.225, 0.175), "walker thigh length 0.225 (stock) -> 0.175"),
        _quadruped("QuadrupedTorsoDensityIncrease", (1000.0, 2000.0), "quadruped torso density 1000 -> 2000"),
        _quadruped("QuadrupedTorsoDensityDecrease", (2000.0, 1000.0), "quadruped torso density 2000 -> 1000"),
        _cartpole("CartpolePoleLengthIncrease", (1.0, 2.0), "cartpole swing-up pole length 1 -> 2"),
        _cartpole("CartpolePoleLengthDecrease", (2.0, 1.0), "cartpole swing-up pole length 2 -> 1"),
        # Balance needs a larger change than swing-up. In a PPO pilot (the exploration study's small preset, 3
        # seeds) a policy that balances the stock 1 m pole (return ~1000) still scored 995-999 on a 2 m or 2.5 m
        # pole, so 1 -> 2 is no novelty for it (3 m: 760-900); on a 4 m pole it fell to 436-620, below applying
        # no force at all (~790; random actions ~450), and PPO recovered to > 900 within 30k-185k steps.
        _cartpole("CartpoleBalancePoleLengthIncrease", (1.0, 4.0), "cartpole balance pole length 1 -> 4", "balance"),
        # The other direction, for chapter 5's "and back" (its walker and quadruped pairs go both ways).
        _cartpole("CartpoleBalancePoleLengthDecrease", (4.0, 1.0), "cartpole balance pole length 4 -> 1", "balance"),
    )
}


def get_novelty(name) -> PhysicsNovelty:
    """The catalogue entry ``name`` (a :class:`PhysicsNovelty` passes through); unknown names raise ``ValueError``."""
    if isinstance(name, PhysicsNovelty):
        return name
    if not isinstance(name, str) or name not in NOVELTIES:
        raise ValueError(f"unknown control novelty {name!r}; allowed: {sorted(NOVELTIES)}")
    return NOVELTIES[name]
