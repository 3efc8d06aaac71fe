"""A faster ``gen_obs`` for MiniGrid envs, identical to MiniGrid's own.

Contract: for every state of a :class:`~minigrid.minigrid_env.MiniGridEnv`, :func:`fast_gen_obs` returns the
same dict as ``MiniGridEnv.gen_obs`` -- ``{"image", "direction", "mission"}`` -- and the same ``image``: a new,
C-contiguous ``uint8`` array of shape ``(agent_view_size, agent_view_size, 3)`` holding the same values, in
every case MiniGrid's code covers:

- the view square of ``get_view_exts()`` turned ``agent_dir + 1`` times to the left (``Grid.slice`` and
  ``Grid.rotate_left``), any ``agent_view_size`` (views larger than the grid included);
- cells outside the grid seen as walls (``Grid.slice`` puts a fresh ``Wall()`` there);
- occlusion (``Grid.process_vis``) unless ``see_through_walls``: a cell stops sight when it is truthy and its
  ``see_behind()`` is false (walls, closed or locked doors, ...); cells left unseen encode as ``(0, 0, 0)``;
- the agent's own cell is always seen: it shows the carried object, or ``empty`` when nothing is carried (its
  occupant in the grid, e.g. an open door, still decides what the agent sees past it);
- every seen object encodes as its own ``encode()`` says (a door's open / closed / locked state included), and
  blocks sight as its own ``see_behind()`` says. No object type is hard-coded, so objects that override either
  (NovGrid's :class:`~otta_lib.novgrid.objects.KeyedDoor`, or any other) stay exact; ``see_behind()`` is asked
  of the same cells, in the same order, as ``process_vis`` asks it, and ``encode()`` once per seen cell.

What it does differently: the view-to-grid cell map (slice, padding and rotation) is computed with numpy once
per (grid size, view size, direction, view corner) and cached; the occlusion sweep runs MiniGrid's loop over
plain Python lists instead of a ``Grid`` copy and numpy scalar indexing; the image is built with one
``np.fromiter`` call instead of a numpy assignment per cell (it converts each value as that assignment does; like
``Grid.encode``, it relies on MiniGrid's contract that ``encode()`` gives three integers).

It applies only to a stock ``Grid`` and to envs that keep MiniGrid's ``gen_obs`` and ``gen_obs_grid``;
:func:`install` leaves other envs alone and :func:`fast_gen_obs` falls back to MiniGrid's code for a grid of
another class. :func:`uninstall` gives an env MiniGrid's own code back (the benchmark's baseline).
"""

from __future__ import annotations

import functools
from itertools import chain

import minigrid.core.grid as _minigrid_grid
import numpy as np
from minigrid.core.constants import OBJECT_TO_IDX
from minigrid.core.grid import Grid
from minigrid.minigrid_env import MiniGridEnv

_EMPTY = (OBJECT_TO_IDX["empty"], 0, 0)  # Grid.encode's code for a seen empty cell
_UNSEEN = (0, 0, 0)  # Grid.encode leaves unseen cells at zero


def _rotate_left(a: np.ndarray) -> np.ndarray:
    """``Grid.rotate_left`` on an array indexed ``[x, y]``: ``out[y, h - 1 - x] = a[x, y]``."""
    return a[::-1].T


@functools.lru_cache(maxsize=4096)
def _view_cells(width: int, height: int, view: int, top_x: int, top_y: int, agent_dir: int) -> tuple[tuple, bool]:
    """Grid cell index (``y * width + x``; ``width * height`` for "outside: a wall") of each view cell.

    The view cells are listed x-major (``vx * view + vy``), as ``Grid.encode`` lays out the image. Also returns
    whether any view cell lies outside the grid.
    """
    xs = np.arange(top_x, top_x + view)[:, None]
    ys = np.arange(top_y, top_y + view)[None, :]
    inside = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)
    cells = np.where(inside, ys * width + xs, width * height)  # [x, y] of the slice, as Grid.slice
    for _ in range(agent_dir + 1):
        cells = _rotate_left(cells)
    return tuple(cells.ravel().tolist()), not bool(inside.all())


def fast_gen_obs(env: MiniGridEnv) -> dict:
    """``MiniGridEnv.gen_obs(env)``, faster (see the module docstring for the contract)."""
    grid = env.grid
    if type(grid) is not Grid:
        return MiniGridEnv.gen_obs(env)
    top_x, top_y, _, _ = env.get_view_exts()  # asserts a valid direction, as gen_obs_grid does
    view = env.agent_view_size
    width, height = grid.width, grid.height
    index, outside = _view_cells(width, height, view, top_x, top_y, env.agent_dir)
    source = grid.grid + [_minigrid_grid.Wall()] if outside else grid.grid
    objs = [source[k] for k in index]
    n = view * view
    agent = (view // 2) * view + view - 1  # (view // 2, view - 1), x-major

    # Grid.process_vis, the same sweep over flat lists (cell (i, j) is objs[i * view + j]).
    if env.see_through_walls:
        seen = [True] * n
    else:
        seen = [False] * n
        seen[agent] = True
        for j in range(view - 1, -1, -1):
            for c in range(j, j + (view - 1) * view, view):  # i = 0 .. view - 2
                if not seen[c]:
                    continue
                cell = objs[c]
                if cell and not cell.see_behind():
                    continue
                seen[c + view] = True
                if j > 0:
                    seen[c + view - 1] = True
                    seen[c - 1] = True
            for c in range(j + (view - 1) * view, j, -view):  # i = view - 1 .. 1
                if not seen[c]:
                    continue
                cell = objs[c]
                if cell and not cell.see_behind():
                    continue
                seen[c - view] = True
                if j > 0:
                    seen[c - view - 1] = True
                    seen[c - 1] = True

    # gen_obs_grid puts the carried object (or nothing) on the agent's cell, after the visibility sweep.
    objs[agent] = env.carrying if env.carrying else None

    # Grid.encode
    # (np.fromiter converts each value as Grid.encode's ``array[i, j, :] = v.encode()`` does.)
    codes = [(_EMPTY if v is None else v.encode()) if s else _UNSEEN for v, s in zip(objs, seen)]
    image = np.fromiter(chain.from_iterable(codes), dtype=np.uint8, count=3 * n).reshape(view, view, 3)
    return {"image": image, "direction": env.agent_dir, "mission": env.mission}


class FastObservation:
    """:func:`fast_gen_obs` of one env, installed as that env's ``gen_obs``.

    A small object holding the env rather than a bound method or closure, so that it pickles and deep-copies
    with the env (the copy's ``gen_obs`` renders the copy), like NovGrid's grid generation hook.
    """

    def __init__(self, env: MiniGridEnv):
        self.env = env

    def __call__(self) -> dict:
        return fast_gen_obs(self.env)


def supports(env) -> bool:
    """Whether ``env`` renders with MiniGrid's stock observation code (which :func:`fast_gen_obs` reproduces)."""
    cls = type(env)
    return (isinstance(env, MiniGridEnv) and cls.gen_obs is MiniGridEnv.gen_obs
            and cls.gen_obs_grid is MiniGridEnv.gen_obs_grid and "gen_obs" not in vars(env))


def install(env: MiniGridEnv) -> MiniGridEnv:
    """Make ``env.gen_obs`` the fast observation (where :func:`supports` it); returns ``env``."""
    if supports(env):
        env.gen_obs = FastObservation(env)
    return env


def uninstall(env: MiniGridEnv) -> MiniGridEnv:
    """Give ``env`` MiniGrid's own ``gen_obs`` back; returns ``env``."""
    if is_installed(env):
        del env.gen_obs
    return env


def is_installed(env) -> bool:
    return isinstance(vars(env).get("gen_obs"), FastObservation)
