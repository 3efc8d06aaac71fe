"""Base grid worlds the NovGrid novelties are paired with (Chapters 3-6).

Each is a plain MiniGrid environment: the novelty is not part of it but injected by
:class:`otta_lib.novgrid.NoveltyInjection`.
"""

from __future__ import annotations

from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Door, Goal, Key, Lava, Wall
from minigrid.envs.crossing import CrossingEnv
from minigrid.envs.doorkey import DoorKeyEnv
from minigrid.envs.empty import EmptyEnv
from minigrid.minigrid_env import MiniGridEnv

from otta_lib.novgrid import observation
from otta_lib.novgrid.objects import KeyedDoor


class TwoKeyDoorKeyEnv(DoorKeyEnv):
    """MiniGrid's DoorKey with a second key: a yellow locked door, a yellow and a blue key on the agent's side.

    ``door_opens_with`` names the key colours that open the door before any novelty (MiniGrid's own rule,
    ``("yellow",)``, by default). ``DoorKeyChange`` then changes which of the two keys opens it.

    The keys' room is at least two cells wide (``size >= 6``): in MiniGrid's one-cell-wide room (DoorKey-5x5, or a
    split wall at column 2) one key can stand between the agent and the other key or the door, and since the agent
    carries one object at a time, no sequence of actions gets past it -- the task would be unsolvable.
    """

    def __init__(self, size: int = 8, door_opens_with: tuple[str, ...] = ("yellow",), **kwargs):
        if size < 6:
            raise ValueError(f"TwoKeyDoorKey needs size >= 6 (a keys' room two cells wide), got size={size!r}")
        self.door_opens_with = tuple(door_opens_with)
        super().__init__(size=size, **kwargs)

    def _gen_grid(self, width, height):
        self.grid = Grid(width, height)
        self.grid.wall_rect(0, 0, width, height)
        self.put_obj(Goal(), width - 2, height - 2)
        split = self._rand_int(3, width - 2)
        self.grid.vert_wall(split, 0)
        self.place_agent(size=(split, height))
        door = KeyedDoor("yellow", is_locked=True, key_colors=frozenset(self.door_opens_with))
        self.put_obj(door, split, self._rand_int(1, height - 2))
        for color in ("yellow", "blue"):
            self.place_obj(Key(color), top=(0, 0), size=(split, height))
        self.mission = "use the key to open the door and then get to the goal"


class LavaShortcutMazeEnv(MiniGridEnv):
    """Chapter 6's maze with a pool of lava lining the side nearest the goal (fixed layout, ``size >= 6``).

    The agent starts in the top-right corner facing down; the goal is in the bottom-right corner. A row of lava
    just above the goal row spans all but the leftmost column. While lava is terminal the only way is the long
    one: down to the passage under an inner wall, along it to the left edge, through the gap and back right.
    When lava is safe, walking straight down through it is a shortcut (about a third of the length).
    """

    def __init__(self, size: int = 8, max_steps: int | None = None, **kwargs):
        if size < 6:
            raise ValueError(f"LavaShortcutMaze needs size >= 6, got {size!r}")
        super().__init__(
            mission_space=MissionSpace(mission_func=self._gen_mission),
            grid_size=size,
            max_steps=max_steps if max_steps is not None else 10 * size * size,
            **kwargs,
        )

    @staticmethod
    def _gen_mission():
        return "get to the green goal square"

    def _gen_grid(self, width, height):
        self.grid = Grid(width, height)
        self.grid.wall_rect(0, 0, width, height)
        lava_row = height - 3
        for x in range(2, width - 1):
            self.grid.set(x, lava_row, Lava())
        inner_wall_x = width // 2
        for y in range(1, height - 4):
            self.grid.set(inner_wall_x, y, Wall())
        self.put_obj(Goal(), width - 2, height - 2)
        self.agent_pos = (width - 2, 1)
        self.agent_dir = 1
        self.mission = self._gen_mission()


def lava_maze(size: int = 9, num_crossings: int = 1, **kwargs) -> CrossingEnv:
    """Chapter 4's LavaMaze: MiniGrid's LavaCrossing (rivers of lava with one gap each; odd ``size``)."""
    return CrossingEnv(size=size, num_crossings=num_crossings, obstacle_type=Lava, **kwargs)


def simple_crossing(size: int = 9, num_crossings: int = 1, **kwargs) -> CrossingEnv:
    """MiniGrid's SimpleCrossing (walls with one gap each; odd ``size``): the source task of CrossingBarrier."""
    return CrossingEnv(size=size, num_crossings=num_crossings, obstacle_type=Wall, **kwargs)


def two_key_door_key_either(size: int = 8, **kwargs) -> TwoKeyDoorKeyEnv:
    """TwoKeyDoorKey whose door opens with either key: the source task of ColorRestriction."""
    return TwoKeyDoorKeyEnv(size=size, door_opens_with=("yellow", "blue"), **kwargs)


# name -> (constructor, allowed sizes predicate description, predicate)
BASE_ENVS = {
    "DoorKey": (DoorKeyEnv, "size >= 5", lambda s: s >= 5),
    "TwoKeyDoorKey": (TwoKeyDoorKeyEnv, "size >= 6", lambda s: s >= 6),
    "TwoKeyDoorKeyEither": (two_key_door_key_either, "size >= 6", lambda s: s >= 6),
    "Empty": (EmptyEnv, "size >= 4", lambda s: s >= 4),
    "LavaShortcutMaze": (LavaShortcutMazeEnv, "size >= 6", lambda s: s >= 6),
    "LavaMaze": (lava_maze, "odd size >= 5", lambda s: s >= 5 and s % 2 == 1),
    "SimpleCrossing": (simple_crossing, "odd size >= 5", lambda s: s >= 5 and s % 2 == 1),
}


# Far above any grid of the thesis (9x9 at most); a grid is size^2 cells of Python objects, so an unchecked
# size of 10**6 would die as a bare MemoryError instead of naming the bad value.
MAX_SIZE = 64


def make_base_env(name: str, size: int, **kwargs) -> MiniGridEnv:
    """Construct a base grid world by name; unknown names or sizes are a ``ValueError`` naming the choices.

    Its ``gen_obs`` is :mod:`otta_lib.novgrid.observation`'s faster one, identical to MiniGrid's.
    """
    if name not in BASE_ENVS:
        raise ValueError(f"unknown NovGrid base env {name!r}; allowed: {sorted(BASE_ENVS)}")
    ctor, rule, ok = BASE_ENVS[name]
    if isinstance(size, bool) or not isinstance(size, int) or not ok(size) or size > MAX_SIZE:
        raise ValueError(f"{name} needs {rule} and size <= {MAX_SIZE}, got size={size!r}")
    return observation.install(ctor(size=size, **kwargs))
