"""A breadth-first planner over copies of a MiniGrid env: the shortest action sequence to a positive reward.

Used by tests as a *converged policy* and as a solvability check; exhaustive, so for small grids only.
"""

import copy
from collections import deque

ACTIONS = (0, 1, 2, 3, 4, 5)  # left, right, forward, pickup, drop, toggle


def _key(env):
    carrying = env.carrying and (env.carrying.type, env.carrying.color)
    return tuple(env.agent_pos), env.agent_dir, carrying, env.grid.encode().tobytes()


def plan(env, max_nodes: int = 200_000) -> list[int] | None:
    """Shortest action list from ``env``'s current state to a positive reward, or ``None`` if there is none."""
    start = copy.deepcopy(env.unwrapped)
    queue, seen = deque([(start, [])]), {_key(start)}
    while queue and len(seen) < max_nodes:
        state, actions = queue.popleft()
        for a in ACTIONS:
            nxt = copy.deepcopy(state)
            _, reward, terminated, _, _ = nxt.step(a)
            if reward > 0:
                return actions + [a]
            if terminated or _key(nxt) in seen:
                continue
            seen.add(_key(nxt))
            queue.append((nxt, actions + [a]))
    return None
