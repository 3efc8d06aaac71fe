"""Chapter 7's concept-labelled tasks on NovGrid: concept labels from the symbolic state, and the three scene
families of the thesis's CBWM tasks (appendix "Concept Bottleneck World Model Tasks") as NovGrid novelties.

The substitution. The thesis ran CBWM on LIBERO scenes in robosuite, with concepts "the multi-hot encoding of
whether objects are or are not present in the scene". Neither can run here (LIBERO's demonstrations and meshes
come from a hub this machine cannot reach, and robosuite needs an older MuJoCo than dm_control's), so the same
experimental design is built on NovGrid: pixel observations of the agent's view, concept labels read off the
world's symbolic state, and one pick-and-place task per LIBERO scene -- *pick up the target object and carry it
into the green goal square* (the basket / plate) -- with the appendix's variants as novelties.

**Concepts** (:data:`CONCEPT_NAMES`, one 0/1 label each, in this order):

- ``see_{type}_{colour}`` for every pickable type (key, ball, box) and MiniGrid colour: an object of that kind lies
  in a cell the agent sees (its view, with occlusion; its own cell excluded -- the view shows the carried object
  there). This is LIBERO's object-presence multi-hot, limited to the view because the decoder reconstructs the
  view: an intervention on a presence concept has a place in the image to act on.
- ``see_door``, ``see_door_open``, ``see_door_locked``: a door / an open door / a locked door is in view.
- ``see_goal``, ``see_lava``: the goal square (where the reward is paid) / lava (what ends an episode) is in view.
  Lava is terrain, left out of the symbolic state's objects, so it is read from the view's cells.
- ``carry_{type}_{colour}``: what the agent holds -- the thesis's "grasped" concept, per object.
- ``front_blocked``: the cell ahead cannot be entered (a wall, a closed door, an object): whether ``forward``
  moves. The surroundings novelties below (an obstruction, a blocked path, a shortcut) change exactly where this
  holds, so it is the concept those novelties are expected to move.

:func:`concept_labels` computes them for any MiniGrid env; :class:`ConceptLabels` puts them in
``info["concepts"]`` (float32, in :data:`CONCEPT_NAMES` order, or a chosen subset) at every reset and step.

**Scene families** (all 8x8, fixed layouts like LIBERO's scenes; the agent's initial direction is random). Each
variant is a NovGrid novelty on its scene: the base task is the source, the variant the target. The
``chapter_category`` of each (:data:`SCENE_CATEGORIES`) is the chapter's: ``target object / location``,
``initial distance`` or ``surroundings`` (``nuisance``, ``barrier`` or ``shortcut``); its NovGrid ontology
coordinates (object x unary / non-unary x barrier / delta / shortcut) are on the :class:`Novelty` as usual.

=========================  ==============================  =====================================  ===============
LIBERO scene / variant     NovGrid novelty                 change                                 category
=========================  ==============================  =====================================  ===============
OBJECT_SCENE, milk         ``ObjectSceneTargetMilk``       target: red ball -> blue key           target (delta)
OBJECT_SCENE, butter       ``ObjectSceneTargetButter``     target: red ball -> yellow ball        target (delta)
OBJECT_SCENE, plate on top ``ObjectSceneStacked``          the target starts inside a grey box    surroundings:
                                                           (open it first: "unstacking")          barrier
LIVING_ROOM_SCENE2, in     ``LivingRoomInBasket``          walls on three sides of the target     surroundings:
another basket                                                                                    barrier
LIVING_ROOM_SCENE2,        ``LivingRoomFarther``           the agent starts farther from the      initial
spawns farther                                             target                                 distance
(added: a nuisance)        ``LivingRoomNuisance``          two distractor objects off the path    surroundings:
                                                                                                  nuisance
SPATIAL_SCENE, cookies     ``SpatialSceneCookies``         the target is replaced, in its cell,   target (delta)
                                                           by a purple key
SPATIAL_SCENE, blocked by  ``SpatialSceneBlocked``         a wall ("cabinet") between the agent   surroundings:
cabinet                                                    and the target                         barrier
SPATIAL_SCENE, both        ``SpatialSceneCookiesBlocked``  both of the above                      target +
                                                                                                  surroundings
(reverse of blocked)       ``SpatialSceneUnblocked``       the cabinet is removed                 surroundings:
                                                           (on ``SpatialSceneBlocked``)           shortcut
=========================  ==============================  =====================================  ===============

``LivingRoomFarther`` moves the agent, not the target: the appendix's variant moved the sauce, but the chapter's
category is "initial robot pose that varies in distance from the target", and moving the agent keeps the target's
concepts and cell unchanged, so the novelty is the distance alone. The nuisance and shortcut variants are not in
the appendix's list; the chapter's third category names them, so they are here.
"""

from __future__ import annotations

from typing import Sequence

import gymnasium as gym
import numpy as np
from minigrid.core.actions import Actions
from minigrid.core.constants import COLOR_NAMES
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Ball, Box, Goal, Key, Wall
from minigrid.minigrid_env import MiniGridEnv

from otta_lib.novgrid.catalogue import Novelty
from otta_lib.novgrid.rules import Rule, find_cells
from otta_lib.novgrid.symbolic import symbolic_state

# ------------------------------------------------------------------------------------------------- concepts
PICKABLE = ("key", "ball", "box")
COLORS = tuple(COLOR_NAMES)  # MiniGrid's six, in its order
VIEW_CONCEPTS = ("see_door", "see_door_open", "see_door_locked", "see_goal", "see_lava")
CONCEPT_NAMES: tuple[str, ...] = (
    tuple(f"see_{t}_{c}" for t in PICKABLE for c in COLORS) + VIEW_CONCEPTS
    + tuple(f"carry_{t}_{c}" for t in PICKABLE for c in COLORS) + ("front_blocked",)
)
_DOOR_OPEN, _DOOR_LOCKED = 0, 2  # MiniGrid's door state encoding (1 is closed)


def _visible_cells(env: MiniGridEnv) -> set[tuple[int, int]]:
    """Grid cells the agent sees (MiniGrid's view and occlusion), without the agent's own cell."""
    _, vis_mask = MiniGridEnv.gen_obs_grid(env)
    seen = set()
    agent = tuple(int(v) for v in env.agent_pos)
    view = env.agent_view_size
    for y in range(env.grid.height):
        for x in range(env.grid.width):
            vx, vy = env.get_view_coords(x, y)
            if 0 <= vx < view and 0 <= vy < view and vis_mask[vx, vy] and (x, y) != agent:
                seen.add((x, y))
    return seen


def concept_values(env) -> dict[str, bool]:
    """Every concept of :data:`CONCEPT_NAMES` for the current state of ``env.unwrapped`` (see the module
    docstring for each one's definition). Objects, what the agent carries and the cell ahead come from
    :func:`~otta_lib.novgrid.symbolic.symbolic_state`; which cells are in view from MiniGrid's own view."""
    base = env.unwrapped
    if not isinstance(base, MiniGridEnv):
        raise ValueError(f"concept labels are read from a MiniGrid env's symbolic state; {type(base).__name__} "
                         f"is not one (an env with no concepts)")
    state = symbolic_state(base)
    seen = _visible_cells(base)
    values = dict.fromkeys(CONCEPT_NAMES, False)
    for obj in state["objects"]:
        if (obj["x"], obj["y"]) not in seen:
            continue
        if obj["type"] in PICKABLE:
            values[f"see_{obj['type']}_{obj['color']}"] = True
        elif obj["type"] == "door":
            values["see_door"] = True
            values["see_door_open"] |= obj["state"] == _DOOR_OPEN
            values["see_door_locked"] |= obj["state"] == _DOOR_LOCKED
        elif obj["type"] == "goal":
            values["see_goal"] = True
    # lava is terrain: not among the symbolic state's objects, so it is read off the grid's seen cells
    values["see_lava"] = any((cell := base.grid.get(x, y)) is not None and cell.type == "lava" for x, y in seen)
    carrying = state["agent"]["carrying"]
    if carrying is not None and carrying["type"] in PICKABLE:
        values[f"carry_{carrying['type']}_{carrying['color']}"] = True
    front = base.grid.get(*base.front_pos)
    values["front_blocked"] = front is not None and not front.can_overlap()
    return values


def check_concept_names(names: Sequence[str]) -> tuple[str, ...]:
    """``names`` as a tuple, each one of :data:`CONCEPT_NAMES` and none twice; otherwise a ``ValueError`` naming
    the bad ones and what is allowed."""
    names = tuple(names)
    unknown = [n for n in names if n not in CONCEPT_NAMES]
    if unknown:
        raise ValueError(f"unknown concepts {unknown}; allowed: {list(CONCEPT_NAMES)}")
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"concept names must be a non-empty list without repeats, got {list(names)}")
    return names


def concept_labels(env, names: Sequence[str] = CONCEPT_NAMES) -> np.ndarray:
    """The 0/1 labels of ``names`` (default: every concept) for ``env``'s current state, as float32."""
    values = concept_values(env)
    return np.array([values[n] for n in check_concept_names(names)], dtype=np.float32)


class ConceptLabels(gym.Wrapper):
    """Adds ``info["concepts"]``, the labels of :attr:`names` for the state just reached, at every reset and
    step. Wrap a NovGrid env anywhere outside its :class:`~otta_lib.novgrid.NoveltyInjection` (it reads the
    MiniGrid env underneath and leaves observations alone)."""

    def __init__(self, env: gym.Env, names: Sequence[str] = CONCEPT_NAMES):
        super().__init__(env)
        if not isinstance(env.unwrapped, MiniGridEnv):
            raise ValueError(f"ConceptLabels needs a MiniGrid (NovGrid) env, the only ones with concept labels; "
                             f"got {type(env.unwrapped).__name__}")
        self.names = check_concept_names(names)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, {**info, "concepts": concept_labels(self.env, self.names)}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "concepts": concept_labels(self.env, self.names)}


# ------------------------------------------------------------------------------------------------- scenes
SCENE_SIZE = 8
#: A scene's actions, in its ``Discrete(5)`` order, as MiniGrid's. MiniGrid's ``drop`` and ``done`` are left out:
#: the task never needs them (the goal square takes the carried object), ``done`` does nothing, and ``drop`` undoes
#: a pick-up -- with it a uniformly random policy completes SpatialScene in 2 of 400 episodes of 256 steps
#: (it picks the target up in 31% of them and drops it again), without it in 16 (``data/pilots/cbwm-actions``).
SCENE_ACTIONS: tuple[Actions, ...] = (Actions.left, Actions.right, Actions.forward, Actions.pickup, Actions.toggle)


class SceneEnv(MiniGridEnv):
    """A fixed room: pick up the target object and walk into the green goal square (the "basket") with it.

    Entering the goal ends the episode either way (as MiniGrid's goal does); it pays MiniGrid's time-discounted
    reward ``1 - 0.9 t / max_steps`` only when the agent carries the target. A subclass gives the layout as class
    attributes: ``objects`` (cell -> (type, colour)), ``target`` (the cell of the target object), ``goal``,
    ``start`` (the agent's cell), and the cells the scene's novelties use (``far_start``, ``distractors``,
    ``cabinet``). The agent's initial direction is drawn from the env's RNG. Its action space is
    ``Discrete(5)``, the actions :data:`SCENE_ACTIONS` in that order.
    """

    objects: dict[tuple[int, int], tuple[str, str]] = {}
    target: tuple[int, int] = (0, 0)
    goal: tuple[int, int] = (6, 6)
    start: tuple[int, int] = (1, 1)
    far_start: tuple[int, int] | None = None
    distractors: dict[tuple[int, int], tuple[str, str]] = {}
    cabinet: tuple[tuple[int, int], ...] = ()
    blocked: bool = False  # the cabinet stands in the source task (SpatialSceneBlocked)

    def __init__(self, size: int = SCENE_SIZE, max_steps: int | None = None, **kwargs):
        if size != SCENE_SIZE:
            raise ValueError(f"{type(self).__name__} is a fixed {SCENE_SIZE}x{SCENE_SIZE} scene, got size={size!r}")
        super().__init__(mission_space=MissionSpace(mission_func=self._gen_mission), grid_size=size,
                         max_steps=max_steps if max_steps is not None else 4 * size * size, **kwargs)
        self.action_space = gym.spaces.Discrete(len(SCENE_ACTIONS))

    @staticmethod
    def _gen_mission():
        return "put the target object in the basket"

    def _gen_grid(self, width, height):
        self.grid = Grid(width, height)
        self.grid.wall_rect(0, 0, width, height)
        self.put_obj(Goal(), *self.goal)
        for cell, kind in self.objects.items():
            self.put_obj(make_object(*kind), *cell)
        if self.blocked:
            for cell in self.cabinet:
                self.grid.set(*cell, Wall())
        self.target_kind = self.objects[self.target]
        self.agent_pos, self.agent_dir = self.start, self._rand_int(0, 4)
        self.mission = self._gen_mission()

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"{type(self).__name__} takes an action in 0..{len(SCENE_ACTIONS) - 1} "
                             f"({', '.join(a.name for a in SCENE_ACTIONS)}), got {action!r}")
        obs, reward, terminated, truncated, info = super().step(SCENE_ACTIONS[int(action)])
        if terminated and tuple(self.agent_pos) == tuple(self.goal):
            held = self.carrying
            if held is None or (held.type, held.color) != tuple(self.target_kind):
                reward = 0.0   # walked into the basket without the target: the episode ends unpaid
        return obs, reward, terminated, truncated, info


def make_object(type_name: str, color: str):
    makers = {"key": Key, "ball": Ball, "box": Box}
    if type_name not in makers or color not in COLORS:
        raise ValueError(f"a scene object is one of {sorted(makers)} in one of {list(COLORS)}, got "
                         f"{type_name!r} {color!r}")
    return makers[type_name](color)


class ObjectSceneEnv(SceneEnv):
    """LIBERO_OBJECT_SCENE (pick up the tomato sauce and place it in the basket): three groceries in a row --
    the red ball (tomato sauce, the target), the blue key (milk), the yellow ball (butter) -- and the basket in
    the far corner."""

    objects = {(2, 2): ("ball", "red"), (4, 2): ("key", "blue"), (6, 2): ("ball", "yellow")}
    target, goal, start = (2, 2), (6, 6), (1, 6)


class LivingRoomSceneEnv(SceneEnv):
    """LIBERO_LIVING_ROOM_SCENE2 (put the tomato sauce in the basket): the red ball near the agent's start, a
    green box and a purple key around the room."""

    objects = {(5, 2): ("ball", "red"), (2, 4): ("box", "green"), (6, 4): ("key", "purple")}
    target, goal, start, far_start = (5, 2), (6, 6), (3, 2), (1, 6)
    distractors = {(1, 1): ("ball", "grey"), (3, 6): ("box", "blue")}


class SpatialSceneEnv(SceneEnv):
    """LIBERO_SPATIAL_SCENE (pick up the black bowl on the stove and place it on the plate): the green ball
    (the bowl) at the far side, a red box and a blue ball elsewhere, the plate by the start. ``cabinet`` is the
    wall that ``SpatialSceneBlocked`` puts between the agent and the bowl."""

    objects = {(5, 3): ("ball", "green"), (3, 5): ("box", "red"), (6, 6): ("ball", "blue")}
    target, goal, start = (5, 3), (1, 6), (1, 2)
    cabinet = ((4, 1), (4, 2), (4, 3), (4, 4))


class SpatialSceneBlockedEnv(SpatialSceneEnv):
    """The spatial scene with its cabinet standing: the source task of ``SpatialSceneUnblocked``."""

    blocked = True


# ------------------------------------------------------------------------------------------------- rules
def _scene(env, rule: str) -> SceneEnv:
    base = env.unwrapped
    if not isinstance(base, SceneEnv):
        raise ValueError(f"{rule} applies to the chapter-7 scenes ({', '.join(SCENE_ENVS)}), not "
                         f"{type(base).__name__}")
    return base


def _target_object(env: SceneEnv):
    cell = env.grid.get(*env.target)
    if cell is None:
        raise ValueError(f"{type(env).__name__} has no object at its target cell {env.target}")
    return cell


class SceneTarget(Rule):
    """Which of the scene's objects is the target: ``"default"`` (the scene's own) or a (type, colour) that is in
    the scene."""

    kind, default = "grid", "default"

    def check(self, env, setting):
        base = _scene(env, "SceneTarget")
        if setting != "default" and tuple(setting) not in set(base.objects.values()):
            raise ValueError(f"target {setting!r} is not among the scene's objects {sorted(base.objects.values())}")

    def on_reset(self, env, setting):
        if setting != "default":
            env.target_kind = tuple(setting)


class TargetReplaced(Rule):
    """``None`` or a (type, colour): the target object is replaced, in its cell, by a new object of that kind,
    which becomes the target."""

    kind, default = "grid", None

    def check(self, env, setting):
        base = _scene(env, "TargetReplaced")
        _target_object(base)
        if setting is not None:
            make_object(*setting)

    def on_reset(self, env, setting):
        if setting is not None:
            env.grid.set(*env.target, make_object(*setting))
            env.target_kind = tuple(setting)


class TargetCovered(Rule):
    """Whether the target starts inside a grey box (the LIBERO plate on top): toggling the box opens it and
    leaves the target in its cell."""

    kind, default = "grid", False

    def check(self, env, setting):
        _target_object(_scene(env, "TargetCovered"))

    def on_reset(self, env, setting):
        if setting:
            env.grid.set(*env.target, Box("grey", contains=env.grid.get(*env.target)))


class TargetEnclosed(Rule):
    """Whether walls stand left of, right of and above the target (the LIBERO sauce starting in another basket):
    it is reachable only from below."""

    kind, default = "grid", False

    @staticmethod
    def cells(env):
        x, y = env.target
        return ((x - 1, y), (x + 1, y), (x, y - 1))

    def check(self, env, setting):
        base = _scene(env, "TargetEnclosed")
        if setting:
            x, y = base.target
            taken = [c for c in self.cells(base) if base.grid.get(*c) is not None and base.grid.get(*c).type != "wall"]
            if taken or base.grid.get(x, y + 1) is not None:
                raise ValueError(f"the target at {base.target} cannot be enclosed: cells {taken or [(x, y + 1)]} "
                                 f"are taken")

    def on_reset(self, env, setting):
        if setting:
            for cell in self.cells(env):
                env.grid.set(*cell, Wall())


class AgentStart(Rule):
    """Where the agent starts: ``"default"`` (the scene's ``start``) or ``"far"`` (its ``far_start``)."""

    kind, default = "grid", "default"

    def check(self, env, setting):
        base = _scene(env, "AgentStart")
        if setting not in ("default", "far"):
            raise ValueError(f"AgentStart setting {setting!r} is not 'default' or 'far'")
        if setting == "far" and base.far_start is None:
            raise ValueError(f"{type(base).__name__} has no far_start")

    def on_reset(self, env, setting):
        if setting == "far":
            env.agent_pos = env.far_start


class Distractors(Rule):
    """Whether the scene's ``distractors`` (objects off the task's path) are in the room."""

    kind, default = "grid", False

    def check(self, env, setting):
        base = _scene(env, "Distractors")
        if setting and not base.distractors:
            raise ValueError(f"{type(base).__name__} has no distractors")

    def on_reset(self, env, setting):
        if setting:
            for cell, kind in env.distractors.items():
                env.put_obj(make_object(*kind), *cell)


class Cabinet(Rule):
    """Whether the scene's ``cabinet`` (a wall between the agent and the target) stands: ``None`` (as the scene
    has it), ``True`` or ``False``. The default is ``None``, not ``False``: NovGrid skips a rule at its default,
    and removing the cabinet of ``SpatialSceneBlocked`` is a change."""

    kind, default = "grid", None

    def check(self, env, setting):
        base = _scene(env, "Cabinet")
        if setting not in (None, True, False):
            raise ValueError(f"Cabinet setting {setting!r} is not None, True or False")
        if not base.cabinet:
            raise ValueError(f"{type(base).__name__} has no cabinet cells")

    def on_reset(self, env, setting):
        if setting is not None:
            for cell in env.cabinet:
                env.grid.set(*cell, Wall() if setting else None)


class Together(Rule):
    """Several grid rules changed as one property (a combined variant): the setting is one setting per rule."""

    kind = "grid"

    def __init__(self, *rules: Rule):
        self.rules = tuple(rules)
        self.default = tuple(r.default for r in self.rules)

    def _pairs(self, setting):
        setting = tuple(setting)
        if len(setting) != len(self.rules):
            raise ValueError(f"{self!r} takes one setting per rule ({len(self.rules)}), got {setting!r}")
        return zip(self.rules, setting)

    def check(self, env, setting):
        for rule, value in self._pairs(setting):
            rule.check(env, value)

    def on_reset(self, env, setting):
        for rule, value in self._pairs(setting):
            if not rule.is_default(value):
                rule.on_reset(env, value)

    def is_default(self, setting):
        return tuple(setting) == self.default

    def __repr__(self):
        return f"Together({', '.join(map(repr, self.rules))})"

    def __eq__(self, other):
        return type(other) is Together and other.rules == self.rules

    def __hash__(self):
        return hash((Together, self.rules))


# ------------------------------------------------------------------------------------------------- catalogue
#: The scenes as NovGrid base envs: name -> (constructor, allowed sizes, predicate), as in ``envs.BASE_ENVS``.
SCENE_ENVS = {
    "ObjectScene": (ObjectSceneEnv, f"size == {SCENE_SIZE}", lambda s: s == SCENE_SIZE),
    "LivingRoomScene": (LivingRoomSceneEnv, f"size == {SCENE_SIZE}", lambda s: s == SCENE_SIZE),
    "SpatialScene": (SpatialSceneEnv, f"size == {SCENE_SIZE}", lambda s: s == SCENE_SIZE),
    "SpatialSceneBlocked": (SpatialSceneBlockedEnv, f"size == {SCENE_SIZE}", lambda s: s == SCENE_SIZE),
}
SCENE_SIZES = {name: (SCENE_SIZE,) for name in SCENE_ENVS}

_SCENE_NOVELTIES = (
    # (novelty, chapter category)
    (Novelty("ObjectSceneTargetMilk", "object", "non-unary", "delta",
             "The target changes from the red ball (tomato sauce) to the blue key (milk) of the same scene.",
             SceneTarget(), "default", ("key", "blue"), "ObjectScene", change="target: red ball → blue key"),
     "target object / location"),
    (Novelty("ObjectSceneTargetButter", "object", "non-unary", "delta",
             "The target changes from the red ball (tomato sauce) to the yellow ball (butter) of the same scene.",
             SceneTarget(), "default", ("ball", "yellow"), "ObjectScene", change="target: red ball → yellow ball"),
     "target object / location"),
    (Novelty("ObjectSceneStacked", "object", "non-unary", "barrier",
             "The target starts inside a grey box (LIBERO's plate on top): the box must be opened first.",
             TargetCovered(), False, True, "ObjectScene", change="target: uncovered → inside a box"),
     "surroundings: barrier"),
    (Novelty("LivingRoomInBasket", "object", "non-unary", "barrier",
             "Walls on three sides of the target (LIBERO's sauce in another basket): reachable from below only.",
             TargetEnclosed(), False, True, "LivingRoomScene", change="target: open → walled on three sides"),
     "surroundings: barrier"),
    (Novelty("LivingRoomFarther", "object", "unary", "barrier",
             "The agent starts farther from the target (LIBERO's sauce spawning farther away).",
             AgentStart(), "default", "far", "LivingRoomScene", change="agent start: near → far"),
     "initial distance"),
    (Novelty("LivingRoomNuisance", "object", "unary", "delta",
             "Two distractor objects appear off the task's path: the world changes, the policy need not.",
             Distractors(), False, True, "LivingRoomScene", change="distractors: none → two"),
     "surroundings: nuisance"),
    (Novelty("SpatialSceneCookies", "object", "unary", "delta",
             "The target (green ball, the bowl) is replaced in its cell by a purple key (the cookies).",
             TargetReplaced(), None, ("key", "purple"), "SpatialScene", change="target: green ball → purple key"),
     "target object / location"),
    (Novelty("SpatialSceneBlocked", "object", "unary", "barrier",
             "A wall (LIBERO's cabinet) stands between the agent and the target: the direct path is blocked.",
             Cabinet(), None, True, "SpatialScene", change="cabinet: absent → blocking"),
     "surroundings: barrier"),
    (Novelty("SpatialSceneCookiesBlocked", "object", "non-unary", "barrier",
             "Both: the target is replaced by a purple key and the cabinet blocks the direct path.",
             Together(TargetReplaced(), Cabinet()), (None, None), (("key", "purple"), True), "SpatialScene",
             change="target and cabinet: green ball, absent → purple key, blocking"),
     "target object / location + surroundings: barrier"),
    (Novelty("SpatialSceneUnblocked", "object", "unary", "shortcut",
             "The cabinet that blocked the direct path to the target is removed.",
             Cabinet(), None, False, "SpatialSceneBlocked", change="cabinet: blocking → absent"),
     "surroundings: shortcut"),
)
SCENE_NOVELTIES: dict[str, Novelty] = {n.name: n for n, _ in _SCENE_NOVELTIES}
#: Each scene novelty's category in the chapter's three (target object / location, initial distance,
#: surroundings: nuisance / barrier / shortcut).
SCENE_CATEGORIES: dict[str, str] = {n.name: category for n, category in _SCENE_NOVELTIES}
#: The scene family (LIBERO scene) of each base env.
SCENE_FAMILIES = {"ObjectScene": "LIBERO_OBJECT_SCENE", "LivingRoomScene": "LIBERO_LIVING_ROOM_SCENE2",
                  "SpatialScene": "LIBERO_SPATIAL_SCENE", "SpatialSceneBlocked": "LIBERO_SPATIAL_SCENE"}


__all__ = ["CONCEPT_NAMES", "ConceptLabels", "concept_labels", "concept_values", "check_concept_names",
           "SCENE_ACTIONS", "SceneEnv", "ObjectSceneEnv", "LivingRoomSceneEnv", "SpatialSceneEnv",
           "SpatialSceneBlockedEnv",
           "SCENE_ENVS", "SCENE_SIZES", "SCENE_NOVELTIES", "SCENE_CATEGORIES", "SCENE_FAMILIES"]
