"""Symbolic state of a MiniGrid world: the agent and every object, as a dict and as a fixed-length vector.

WorldCloner (Chapter 6) learns rules over the vector; CBWM (Chapter 7) takes concept labels from the dict.

Contract. The *agent* part is its cell ``(x, y)``, direction (MiniGrid's 0=right, 1=down, 2=left, 3=up) and
what it carries (type and colour, or nothing). The *front* part is the cell in front of the agent (type,
colour, state), so a rule can see what a ``forward`` or ``toggle`` meets. *Objects* are every grid cell that is
not terrain -- keys, balls, boxes, doors, goals; walls and lava are terrain, fixed within an episode and left
out so the vector stays short. Each object has a type, colour, cell and state (doors: 0 open, 1 closed,
2 locked, MiniGrid's encoding; other objects 0). Categorical values use MiniGrid's ``OBJECT_TO_IDX`` and
``COLOR_TO_IDX``; "nothing" is type ``empty``.

The vector has one block of ``(x, y, state)`` per *slot*; a :class:`SymbolicLayout` fixes the slots for an env
(one per object of each type and colour the env can hold, in any phase). Objects of the same type and colour
fill their slots in row-major order of their cells; an absent object (carried, used up) is ``(-1, -1, -1)``.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from minigrid.core.constants import COLOR_TO_IDX, IDX_TO_COLOR, IDX_TO_OBJECT, OBJECT_TO_IDX
from minigrid.core.world_object import Ball, Box, Door, Goal, Key

TERRAIN = frozenset({"wall", "lava", "floor"})
AGENT_FEATURES = ("agent_x", "agent_y", "agent_dir", "carrying_type", "carrying_color",
                  "front_type", "front_color", "front_state")
SLOT_FEATURES = ("x", "y", "state")
_EMPTY = OBJECT_TO_IDX["empty"]


def _state_of(obj) -> int:
    return int(obj.encode()[2]) if obj.type == "door" else 0


def objects_of(env) -> list[tuple[tuple[int, int], object]]:
    """Non-terrain objects on the grid, in row-major order of their cells."""
    grid, found = env.grid, []
    for y in range(grid.height):
        for x in range(grid.width):
            cell = grid.get(x, y)
            if cell is not None and cell.type not in TERRAIN:
                found.append(((x, y), cell))
    return found


def symbolic_state(env) -> dict:
    """The symbolic state of ``env.unwrapped`` as plain Python values (see the module contract)."""
    env = env.unwrapped
    carrying = env.carrying
    front = env.grid.get(*env.front_pos)
    return {
        "agent": {"x": int(env.agent_pos[0]), "y": int(env.agent_pos[1]), "dir": int(env.agent_dir),
                  "carrying": None if carrying is None else {"type": carrying.type, "color": carrying.color}},
        "front": None if front is None else {"type": front.type, "color": front.color, "state": _state_of(front)},
        "objects": [{"type": o.type, "color": o.color, "x": x, "y": y, "state": _state_of(o)}
                    for (x, y), o in objects_of(env)],
    }


@dataclass(frozen=True)
class SymbolicLayout:
    """The slots of the fixed-length feature vector: one ``(type, colour)`` per object the env can hold."""

    slots: tuple[tuple[str, str], ...]

    @classmethod
    def from_envs(cls, envs) -> "SymbolicLayout":
        """Slots covering every object seen in the given freshly reset envs (the most of each kind in any)."""
        most = Counter()
        for env in envs:
            most |= Counter((o.type, o.color) for _, o in objects_of(env.unwrapped))
        return cls(tuple(kind for kind in sorted(most) for _ in range(most[kind])))

    @property
    def names(self) -> tuple[str, ...]:
        names, seen = list(AGENT_FEATURES), Counter()
        for kind in self.slots:
            k = seen[kind]
            seen[kind] += 1
            names += [f"{kind[0]}_{kind[1]}_{k}_{f}" for f in SLOT_FEATURES]
        return tuple(names)

    @property
    def size(self) -> int:
        return len(AGENT_FEATURES) + len(SLOT_FEATURES) * len(self.slots)

    def features(self, env) -> np.ndarray:
        """The state of ``env.unwrapped`` as an ``int32`` vector of length :attr:`size`."""
        env = env.unwrapped
        vec = np.full(self.size, -1, dtype=np.int32)
        carrying, front = env.carrying, env.grid.get(*env.front_pos)
        vec[:len(AGENT_FEATURES)] = (
            env.agent_pos[0], env.agent_pos[1], env.agent_dir,
            OBJECT_TO_IDX[carrying.type] if carrying else _EMPTY, COLOR_TO_IDX[carrying.color] if carrying else 0,
            OBJECT_TO_IDX[front.type] if front else _EMPTY, COLOR_TO_IDX[front.color] if front else 0,
            _state_of(front) if front else 0,
        )
        free = {}
        for i, kind in enumerate(self.slots):
            free.setdefault(kind, []).append(len(AGENT_FEATURES) + len(SLOT_FEATURES) * i)
        for (x, y), obj in objects_of(env):
            offsets = free.get((obj.type, obj.color))
            if not offsets:
                raise ValueError(f"{obj.type} {obj.color} at {(x, y)} has no slot in this layout; "
                                 f"slots: {list(self.slots)}")
            o = offsets.pop(0)
            vec[o:o + 3] = (x, y, _state_of(obj))
        return vec


_MAKE = {"key": Key, "ball": Ball, "box": Box, "goal": Goal}


def _make_object(type_name: str, color: str, state: int):
    if type_name == "door":
        return Door(color, is_open=state == 0, is_locked=state == 2)
    if type_name not in _MAKE:
        raise ValueError(f"cannot rebuild a {type_name!r} from features; known: {sorted(_MAKE) + ['door']}")
    return _MAKE[type_name](color)


def apply_features(env, layout: "SymbolicLayout", vec) -> None:
    """Set ``env.unwrapped`` to the state ``vec`` describes: the inverse of :meth:`SymbolicLayout.features`.

    Terrain (walls, lava) is kept as it is in ``env``; every non-terrain object is removed and rebuilt from its
    slot, the agent placed, its carried object rebuilt. Objects come back as MiniGrid's own classes, so what
    their dynamics were (a :class:`~otta_lib.novgrid.objects.KeyedDoor`'s key colours) is not restored: this is
    for rendering a state, e.g. an imagined one, into the agent's observation.
    """
    env = env.unwrapped
    vec = np.asarray(vec)
    if vec.shape != (layout.size,):
        raise ValueError(f"feature vector has shape {vec.shape}, this layout needs ({layout.size},)")
    for (x, y), _ in objects_of(env):
        env.grid.set(x, y, None)
    agent_x, agent_y, agent_dir, carry_type, carry_color = (int(v) for v in vec[:5])
    env.agent_pos, env.agent_dir = (agent_x, agent_y), agent_dir
    carried = IDX_TO_OBJECT[carry_type]
    env.carrying = None if carried == "empty" else _make_object(carried, IDX_TO_COLOR[carry_color], 0)
    for i, (type_name, color) in enumerate(layout.slots):
        o = len(AGENT_FEATURES) + len(SLOT_FEATURES) * i
        x, y, state = (int(v) for v in vec[o:o + 3])
        if x >= 0:
            env.put_obj(_make_object(type_name, color, state), x, y)


def describe_features(vec: np.ndarray, layout: SymbolicLayout) -> dict[str, str | int]:
    """Readable names for a feature vector (categoricals decoded), for printing rules and debugging."""
    out = dict(zip(layout.names, (int(v) for v in vec)))
    for key in ("carrying", "front"):
        out[f"{key}_type"] = IDX_TO_OBJECT[out[f"{key}_type"]]
        out[f"{key}_color"] = "-" if out[f"{key}_type"] == "empty" else IDX_TO_COLOR[out[f"{key}_color"]]
    return out
