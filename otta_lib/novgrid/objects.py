"""World objects NovGrid adds to MiniGrid's: a door whose lock is its own property."""

from __future__ import annotations

from minigrid.core.world_object import Door, Key


class KeyedDoor(Door):
    """A door that the keys of ``key_colors`` open, after ``keys_required`` of them have been used on it.

    MiniGrid's :class:`~minigrid.core.world_object.Door` opens only with a key of its own colour; here the
    accepted colours are a property of the door, so a novelty can change them without repainting the door (the
    agent sees the same yellow door before and after ``DoorKeyChange``). With ``keys_required == 1`` it behaves
    like MiniGrid's door: the agent keeps the key. With more, each accepted key is inserted (the agent's hands
    are emptied) until enough have been used, then the door unlocks and opens. Type, colour and state encoding
    are MiniGrid's, so observations are unchanged.
    """

    def __init__(self, color: str, is_open: bool = False, is_locked: bool = False,
                 key_colors: frozenset[str] | None = None, keys_required: int = 1):
        super().__init__(color, is_open=is_open, is_locked=is_locked)
        self.key_colors = frozenset(key_colors) if key_colors is not None else frozenset({color})
        self.keys_required = keys_required
        self.keys_inserted = 0

    @classmethod
    def from_door(cls, door: Door) -> "KeyedDoor":
        if isinstance(door, KeyedDoor):
            return door
        keyed = cls(door.color, is_open=door.is_open, is_locked=door.is_locked)
        keyed.init_pos, keyed.cur_pos = door.init_pos, door.cur_pos
        return keyed

    def opens_with(self, obj) -> bool:
        return isinstance(obj, Key) and obj.color in self.key_colors

    def toggle(self, env, pos):
        if not self.is_locked:
            self.is_open = not self.is_open
            return True
        if not self.opens_with(env.carrying):
            return False
        if self.keys_required > 1:
            self.keys_inserted += 1
            env.carrying = None
            if self.keys_inserted < self.keys_required:
                return True
        self.is_locked = False
        self.is_open = True
        return True


def door_opens_with(door: Door, obj) -> bool:
    """Whether ``obj`` unlocks ``door`` (MiniGrid's rule for a plain door, the door's own for a KeyedDoor)."""
    if isinstance(door, KeyedDoor):
        return door.opens_with(obj)
    return isinstance(obj, Key) and obj.color == door.color
