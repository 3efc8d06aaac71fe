"""World properties that a novelty changes: one class per property, each enforcing a *setting* of it.

A rule is stateless; a novelty (:mod:`otta_lib.novgrid.catalogue`) pairs a rule with the setting before and
after injection. Two kinds:

- *grid* rules edit the freshly generated grid at every reset (``on_reset``);
- *step* rules change what an action does (``step``), calling ``inner`` -- the rest of the step chain, ending
  in MiniGrid's own ``step`` -- as many times as the rule needs (once, as a rule, or never).

Rules work on any :class:`~minigrid.minigrid_env.MiniGridEnv`; ``check`` says, on a generated grid, whether a
setting can apply there and raises a ``ValueError`` naming what is missing otherwise.
"""

from __future__ import annotations

from collections import deque
from typing import Any, Callable

from minigrid.core.actions import Actions
from minigrid.core.world_object import Door, Goal, Key, Lava, Wall

from otta_lib.novgrid.objects import KeyedDoor, door_opens_with

StepFn = Callable[[int], tuple]


def _cells(env):
    """Occupied cells in row-major order (reads MiniGrid's flat cell list directly: this runs at every reset)."""
    width = env.grid.width
    for i, cell in enumerate(env.grid.grid):
        if cell is not None:
            yield (i % width, i // width), cell


def find_cells(env, kind):
    """``[((x, y), obj), ...]`` for every grid object that is an instance of ``kind``, in row-major order."""
    return [(pos, cell) for pos, cell in _cells(env) if isinstance(cell, kind)]


def _env_name(env) -> str:
    return type(env).__name__


def _check_positive_int(name: str, setting) -> None:
    if isinstance(setting, bool) or not isinstance(setting, int) or setting < 1:
        raise ValueError(f"{name} must be a positive int, got {setting!r}")


class Rule:
    """Base class: a world property. Subclasses set ``kind`` and ``default`` (MiniGrid's own behaviour)."""

    kind: str = "grid"  # "grid" or "step"
    default: Any = None

    def check(self, env, setting) -> None:
        """Raise ``ValueError`` if ``setting`` cannot apply to ``env`` (called on a freshly generated grid)."""

    def on_reset(self, env, setting) -> None:
        """Edit the grid for ``setting`` (grid rules)."""

    def new_episode_state(self) -> dict:
        return {}

    def step(self, env, setting, state: dict, action: int, inner: StepFn) -> tuple:
        """One step under ``setting`` (step rules); ``inner`` performs the action in the rest of the chain."""
        return inner(action)

    def is_default(self, setting) -> bool:
        return setting == self.default

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def __eq__(self, other):
        return type(self) is type(other)

    def __hash__(self):
        return hash(type(self))


def forward_cells(env, cells: int, inner: StepFn) -> tuple:
    """Move forward up to ``cells`` cells as one step, stopping at whatever blocks or ends the move.

    Moves onto plain empty cells are made directly (no observation is rendered for a cell the agent only passes);
    a move onto anything else goes through ``inner`` so that goals, lava and doors keep their semantics.
    """
    reward = 0.0
    for remaining in range(cells, 0, -1):
        if remaining > 1 and env.grid.get(*env.front_pos) is None:
            env.agent_pos = tuple(env.front_pos)
            continue
        before = tuple(env.agent_pos)
        obs, r, terminated, truncated, info = inner(Actions.forward)
        reward += r
        if remaining == 1 or terminated or truncated or tuple(env.agent_pos) == before:
            return obs, reward, terminated, truncated, info
        env.step_count -= 1  # the whole command is one environment step
    raise AssertionError("unreachable")


# ---------------------------------------------------------------- grid rules (objects)

class GoalPosition(Rule):
    """Where the goal is: ``"default"`` (the env's own) or ``"mirrored"`` (reflected top-to-bottom)."""

    kind, default = "grid", "default"
    SETTINGS = ("default", "mirrored")

    def _target(self, env):
        goals = find_cells(env, Goal)
        if len(goals) != 1:
            raise ValueError(f"GoalPosition needs exactly one goal in {_env_name(env)}, found {len(goals)}")
        (x, y), goal = goals[0]
        return (x, y), goal, (x, env.grid.height - 1 - y)

    def check(self, env, setting):
        if setting not in self.SETTINGS:
            raise ValueError(f"GoalPosition setting {setting!r} is not one of {self.SETTINGS}")
        if setting == "mirrored":
            (x, y), _, new = self._target(env)
            if new == (x, y) or env.grid.get(*new) is not None or tuple(env.agent_pos) == new:
                raise ValueError(f"GoalPosition 'mirrored': cell {new} is not free in {_env_name(env)}")

    def on_reset(self, env, setting):
        if setting == "mirrored":
            old, goal, new = self._target(env)
            if env.grid.get(*new) is not None or tuple(env.agent_pos) == new:
                raise ValueError(f"GoalPosition 'mirrored': cell {new} is not free in this {_env_name(env)} layout")
            env.grid.set(*old, None)
            env.put_obj(goal, *new)


class DoorLocked(Rule):
    """Whether every door is locked (``True``) or closed and unlocked (``False``)."""

    kind, default = "grid", None

    def check(self, env, setting):
        doors = find_cells(env, Door)
        if not doors:
            raise ValueError(f"DoorLocked needs a door; {_env_name(env)} has none")
        if setting:
            keys = [k for _, k in find_cells(env, Key)] + ([env.carrying] if env.carrying else [])
            for pos, door in doors:
                if not any(door_opens_with(door, k) for k in keys):
                    raise ValueError(f"locking the door at {pos} in {_env_name(env)} needs a key that opens it; "
                                     f"keys present: {[k.color for k in keys]}")

    def on_reset(self, env, setting):
        for _, door in find_cells(env, Door):
            door.is_locked = bool(setting)
            door.is_open = False


class DoorKeyColor(Rule):
    """The colour of the key that opens each locked door (MiniGrid: the door's own colour)."""

    kind, default = "grid", None

    def check(self, env, setting):
        locked = [(p, d) for p, d in find_cells(env, Door) if d.is_locked]
        if not locked:
            raise ValueError(f"DoorKeyColor needs a locked door; {_env_name(env)} has none")
        colors = sorted({k.color for _, k in find_cells(env, Key)})
        if setting not in colors:
            raise ValueError(f"DoorKeyColor {setting!r}: {_env_name(env)} has no key of that colour; keys: {colors}")

    def on_reset(self, env, setting):
        for pos, door in find_cells(env, Door):
            keyed = KeyedDoor.from_door(door)
            keyed.key_colors = frozenset({setting})
            env.grid.set(*pos, keyed)


class DoorKeysRequired(Rule):
    """How many keys must be used on each locked door before it opens (MiniGrid: 1).

    When the grid holds fewer opening keys than required, the missing ones are placed, with the env's seeded
    RNG, on free cells reachable from the first such key without passing a door.
    """

    kind, default = "grid", 1

    def check(self, env, setting):
        _check_positive_int("DoorKeysRequired", setting)
        locked = [d for _, d in find_cells(env, Door) if d.is_locked]
        if not locked:
            raise ValueError(f"DoorKeysRequired needs a locked door; {_env_name(env)} has none")
        if not any(door_opens_with(locked[0], k) for _, k in find_cells(env, Key)):
            raise ValueError(f"DoorKeysRequired needs a key that opens the door in {_env_name(env)}")

    def on_reset(self, env, setting):
        for pos, door in find_cells(env, Door):
            if not door.is_locked:
                continue
            keyed = KeyedDoor.from_door(door)
            keyed.keys_required = setting
            env.grid.set(*pos, keyed)
            keys = [(p, k) for p, k in find_cells(env, Key) if keyed.opens_with(k)]
            if keys and len(keys) < setting:
                free = _reachable_free_cells(env, keys[0][0])
                if len(free) < setting - len(keys):
                    raise ValueError(f"DoorKeysRequired {setting}: no room for {setting - len(keys)} more keys "
                                     f"beside the key at {keys[0][0]} in {_env_name(env)}")
                for _ in range(setting - len(keys)):
                    cell = free.pop(env._rand_int(0, len(free)))
                    env.put_obj(Key(keys[0][1].color), *cell)


def _reachable_free_cells(env, start) -> list[tuple[int, int]]:
    """Empty cells reachable from ``start`` through cells that are empty or hold a pickable object."""
    seen, queue, free = {start}, deque([start]), []
    while queue:
        x, y = queue.popleft()
        for nxt in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
            if nxt in seen or not (0 <= nxt[0] < env.grid.width and 0 <= nxt[1] < env.grid.height):
                continue
            cell = env.grid.get(*nxt)
            if cell is None or cell.can_pickup():
                seen.add(nxt)
                queue.append(nxt)
                if cell is None and nxt != tuple(env.agent_pos):
                    free.append(nxt)
    return sorted(free)


class InteriorWallsAreLava(Rule):
    """Whether the walls inside the outer boundary are lava (``True``) or walls (``False``)."""

    kind, default = "grid", False

    def _interior(self, env):
        w, h = env.grid.width, env.grid.height
        return [(p, c) for p, c in find_cells(env, Wall) if 0 < p[0] < w - 1 and 0 < p[1] < h - 1]

    def check(self, env, setting):
        if setting and not self._interior(env):
            raise ValueError(f"InteriorWallsAreLava needs interior walls; {_env_name(env)} has none")

    def on_reset(self, env, setting):
        if setting:
            for pos, _ in self._interior(env):
                env.grid.set(*pos, Lava())


# ---------------------------------------------------------------- step rules (actions and object semantics)

class LavaTerminal(Rule):
    """Whether stepping into lava ends the episode (MiniGrid, ``True``) or lava is safe floor (``False``)."""

    kind, default = "step", True

    def check(self, env, setting):
        if not find_cells(env, Lava):
            raise ValueError(f"LavaTerminal needs lava; {_env_name(env)} has none")

    def step(self, env, setting, state, action, inner):
        if action == Actions.forward:
            pos = tuple(env.front_pos)
            cell = env.grid.get(*pos)
            if isinstance(cell, Lava):
                # MiniGrid ends the episode whenever the cell entered is lava: take it out for the move.
                env.grid.set(*pos, None)
                try:
                    return inner(action)
                finally:
                    env.grid.set(*pos, cell)
        return inner(action)


class PickupCommands(Rule):
    """How many consecutive ``pickup`` commands it takes to pick an object up (MiniGrid: 1)."""

    kind, default = "step", 1

    def check(self, env, setting):
        _check_positive_int("PickupCommands", setting)

    def new_episode_state(self):
        return {"count": 0}

    def step(self, env, setting, state, action, inner):
        if action != Actions.pickup:
            state["count"] = 0
            return inner(action)
        state["count"] += 1
        if state["count"] < setting:
            return inner(Actions.done)  # not yet: the command is a no-op that still takes a step
        state["count"] = 0
        return inner(action)


class InteractableColors(Rule):
    """The colours of objects the agent may pick up or toggle (``None``: all). Doors follow their own lock."""

    kind, default = "step", None

    def check(self, env, setting):
        present = {c.color for _, c in _cells(env) if c.can_pickup()}
        if setting is not None and not (set(setting) & present):
            raise ValueError(f"InteractableColors {sorted(setting)}: {_env_name(env)} has no pickable object of "
                             f"those colours; pickable colours: {sorted(present)}")

    def step(self, env, setting, state, action, inner):
        if action in (Actions.pickup, Actions.toggle):
            cell = env.grid.get(*env.front_pos)
            if cell is not None and not isinstance(cell, Door) and cell.color not in setting:
                return inner(Actions.done)
        return inner(action)


class PickupRadius(Rule):
    """How far ahead (cells, in a straight free line) ``pickup`` reaches (MiniGrid: 1)."""

    kind, default = "step", 1

    def check(self, env, setting):
        _check_positive_int("PickupRadius", setting)

    def step(self, env, setting, state, action, inner):
        if action != Actions.pickup or env.carrying is not None or env.grid.get(*env.front_pos) is not None:
            return inner(action)
        (x, y), (dx, dy) = env.agent_pos, env.dir_vec
        for distance in range(2, setting + 1):
            pos = (x + dx * distance, y + dy * distance)
            if not (0 <= pos[0] < env.grid.width and 0 <= pos[1] < env.grid.height):
                break
            cell = env.grid.get(*pos)
            if cell is None:
                continue
            if cell.can_pickup():
                env.carrying = cell
                cell.cur_pos = (-1, -1)
                env.grid.set(*pos, None)
                return inner(Actions.done)  # the pick is done; the no-op advances time and renders
            break
        return inner(action)


class ActionNoise(Rule):
    """Probability that the commanded action is replaced by a different one, drawn from the env's seeded RNG.

    ``info["action_replaced"]`` tells whether it was. MiniGrid: 0 (deterministic).
    """

    kind, default = "step", 0.0

    def check(self, env, setting):
        if isinstance(setting, bool) or not isinstance(setting, (int, float)) or not 0.0 <= setting <= 1.0:
            raise ValueError(f"ActionNoise must be a probability in [0, 1], got {setting!r}")

    def step(self, env, setting, state, action, inner):
        replaced = bool(env.np_random.random() < setting)
        if replaced:
            others = [a for a in range(env.action_space.n) if a != int(action)]
            action = others[int(env.np_random.integers(len(others)))]
        obs, reward, terminated, truncated, info = inner(action)
        info["action_replaced"] = replaced
        return obs, reward, terminated, truncated, info


class ForwardCells(Rule):
    """How many cells one ``forward`` command moves the agent (MiniGrid: 1)."""

    kind, default = "step", 1

    def check(self, env, setting):
        _check_positive_int("ForwardCells", setting)

    def step(self, env, setting, state, action, inner):
        if action == Actions.forward:
            return forward_cells(env, setting, inner)
        return inner(action)


class Burden(Rule):
    """Movement depends on carrying: ``(cells_when_empty, carrying_moves_every)``; MiniGrid: ``(1, 1)``.

    With empty hands one ``forward`` moves ``cells_when_empty`` cells; while carrying, only every
    ``carrying_moves_every``-th ``forward`` moves the agent (one cell), the others are no-ops.
    """

    kind, default = "step", (1, 1)

    def check(self, env, setting):
        ok = (isinstance(setting, tuple) and len(setting) == 2
              and all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in setting))
        if not ok:
            raise ValueError(f"Burden must be a pair of positive ints (cells_when_empty, carrying_moves_every), "
                             f"got {setting!r}")

    def new_episode_state(self):
        return {"carried_forwards": 0}

    def step(self, env, setting, state, action, inner):
        if action != Actions.forward:
            return inner(action)
        cells_when_empty, every = setting
        if env.carrying is None:
            return forward_cells(env, cells_when_empty, inner)
        state["carried_forwards"] += 1
        if state["carried_forwards"] % every:
            return inner(Actions.done)
        return inner(action)
