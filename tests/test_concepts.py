"""Chapter 7's concept labels and scene families on NovGrid: labels match the symbolic state on hand-made grids
and along random rollouts, the wrapper puts them in every info, each scene variant changes what it claims (and
falls in one of the chapter's categories), delivery pays only with the target, and bad input is a clear error."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from minigrid.core.actions import Actions
from minigrid.core.grid import Grid
from minigrid.core.world_object import Ball, Box, Door, Goal, Key, Lava, Wall

import otta_lib  # noqa: F401  (registers the ids)
from otta_lib.novgrid import NOVELTIES, make_base_env, make_novgrid_env, registered_ids, symbolic_state
from otta_lib.novgrid.concepts import (CONCEPT_NAMES, SCENE_ACTIONS, SCENE_CATEGORIES, SCENE_ENVS, SCENE_NOVELTIES,
                                       ConceptLabels, concept_labels, concept_values)


def blank(size=8):
    """An empty walled room with the agent at (3, 5) facing up (its 7x7 view spans x 0..6, y 0..5)."""
    env = make_base_env("Empty", size)
    env.reset(seed=0)
    env.grid = Grid(size, size)
    env.grid.wall_rect(0, 0, size, size)
    env.agent_pos, env.agent_dir, env.carrying = (3, 5), 3, None
    env.see_through_walls = False  # (MiniGrid's Empty sees through walls)
    return env


def on(values):
    return {name for name, value in values.items() if value}


# ------------------------------------------------------------------------------------------ the vocabulary
def test_the_concepts_are_presence_in_view_door_states_carrying_and_the_cell_ahead():
    assert len(CONCEPT_NAMES) == len(set(CONCEPT_NAMES)) == 18 + 5 + 18 + 1
    assert CONCEPT_NAMES[0] == "see_key_blue" and CONCEPT_NAMES[-1] == "front_blocked"
    assert {"see_ball_red", "see_door_locked", "see_goal", "see_lava", "carry_key_yellow"} <= set(CONCEPT_NAMES)


# ------------------------------------------------------------------------------------------ hand-made grids
def test_labels_on_a_hand_made_grid():
    env = blank()
    env.put_obj(Ball("red"), 3, 4)                 # in view, right ahead: the cell ahead is blocked
    env.put_obj(Door("yellow", is_locked=True), 5, 4)
    env.put_obj(Lava(), 1, 4)
    env.put_obj(Box("green"), 3, 6)                # behind the agent: out of view
    for x in range(1, 7):
        env.grid.set(x, 3, Wall())                 # a wall across the room ...
    env.put_obj(Key("blue"), 3, 2)                 # ... hides this key
    env.carrying = Key("purple")
    values = concept_values(env)
    assert on(values) == {"see_ball_red", "see_door", "see_door_locked", "see_lava", "carry_key_purple",
                          "front_blocked"}, on(values)
    labels = concept_labels(env)
    assert labels.dtype == np.float32 and labels.shape == (len(CONCEPT_NAMES),)
    assert labels[CONCEPT_NAMES.index("see_key_blue")] == 0.0          # occluded ...
    env.see_through_walls = True
    assert concept_values(env)["see_key_blue"]                          # ... unless the env sees through walls
    # against the symbolic state: what is carried, and every object is in it
    state = symbolic_state(env)
    assert state["agent"]["carrying"] == {"type": "key", "color": "purple"}
    assert {(o["type"], o["color"]) for o in state["objects"]} == {("ball", "red"), ("door", "yellow"),
                                                                    ("box", "green"), ("key", "blue")}


def test_an_open_door_and_the_goal_in_view_and_nothing_ahead():
    env = blank()
    env.put_obj(Door("blue", is_open=True), 4, 2)
    env.put_obj(Goal(), 2, 1)
    assert on(concept_values(env)) == {"see_door", "see_door_open", "see_goal"}
    env.agent_pos, env.agent_dir = (3, 6), 1       # turned around: both are behind it now
    assert on(concept_values(env)) == {"front_blocked"}      # facing the bottom wall at (3, 7)


def test_labels_agree_with_the_symbolic_state_and_minigrids_view_along_random_rollouts():
    for novelty in ("ObjectSceneStacked", "LivingRoomNuisance", "SpatialSceneCookiesBlocked", "DoorKeyChange"):
        env = make_novgrid_env(novelty, size=8, injection_episode=1, max_steps=40)
        rng = np.random.default_rng(0)
        env.reset(seed=1)
        for _ in range(150):
            base = env.unwrapped
            values = concept_values(env)
            state = symbolic_state(env)
            agent = (state["agent"]["x"], state["agent"]["y"])
            seen = {(o["type"], o["color"]) for o in state["objects"]
                    if base.agent_sees(o["x"], o["y"]) and (o["x"], o["y"]) != agent}
            for name in CONCEPT_NAMES:
                if name.startswith("see_") and name.count("_") == 2 and name.split("_")[1] in ("key", "ball", "box"):
                    _, kind, color = name.split("_")
                    assert values[name] == ((kind, color) in seen), (novelty, name)
            carrying = state["agent"]["carrying"]
            assert on({n: v for n, v in values.items() if n.startswith("carry_")}) == (
                set() if carrying is None else {f"carry_{carrying['type']}_{carrying['color']}"})
            assert values["see_goal"] == any(k == "goal" for k, _ in seen)
            front = state["front"]
            assert values["front_blocked"] == (front is not None and front["type"] not in ("goal", "lava")
                                               and not (front["type"] == "door" and front["state"] == 0))
            _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
            if term or trunc:
                env.reset()


# ------------------------------------------------------------------------------------------ the wrapper
def test_the_wrapper_puts_the_labels_in_every_reset_and_step_info():
    env = ConceptLabels(make_novgrid_env("SpatialSceneBlocked", size=8, injection_episode=1))
    _, info = env.reset(seed=0)
    assert info["phase"] == "pre" and info["concepts"].dtype == np.float32
    np.testing.assert_array_equal(info["concepts"], concept_labels(env))
    assert info["concepts"][CONCEPT_NAMES.index("carry_ball_green")] == 0.0
    for action in (Actions.left, Actions.forward, Actions.right):
        _, _, _, _, info = env.step(action)
        np.testing.assert_array_equal(info["concepts"], concept_labels(env))
    subset = ConceptLabels(make_novgrid_env("SpatialSceneBlocked", size=8, injection_episode=1),
                           names=["see_goal", "front_blocked"])
    _, info = subset.reset(seed=0)
    assert info["concepts"].shape == (2,)
    np.testing.assert_array_equal(info["concepts"], concept_labels(subset, ["see_goal", "front_blocked"]))


class NotAGrid(gym.Env):
    observation_space = gym.spaces.Box(0, 1, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)


@pytest.mark.parametrize("make, message", [
    (lambda: ConceptLabels(NotAGrid()), r"ConceptLabels needs a MiniGrid \(NovGrid\) env.*got NotAGrid"),
    (lambda: concept_labels(NotAGrid()), r"NotAGrid is not one \(an env with no concepts\)"),
    (lambda: concept_labels(blank(), ["see_teapot"]), r"unknown concepts \['see_teapot'\]; allowed: \['see_key_blue'"),
    (lambda: concept_labels(blank(), ["see_goal", "see_goal"]), r"without repeats, got \['see_goal', 'see_goal'\]"),
    (lambda: make_base_env("ObjectScene", 9), r"ObjectScene needs size == 8"),
])
def test_bad_input_is_a_clear_error(make, message):
    with pytest.raises(ValueError, match=message):
        make()


# ------------------------------------------------------------------------------------------ scenes
def test_every_scene_variant_is_registered_and_in_one_of_the_chapters_categories():
    ids = registered_ids()
    assert set(SCENE_NOVELTIES) <= set(NOVELTIES)
    for name, novelty in SCENE_NOVELTIES.items():
        assert f"NovGrid/{name}-8x8-v0" in ids and f"NovGrid/{name}-8x8-v0" in gym.registry
        assert novelty.default_env in SCENE_ENVS
        assert SCENE_CATEGORIES[name].split(" + ")[0] in ("target object / location", "initial distance",
                                                           "surroundings: nuisance", "surroundings: barrier",
                                                           "surroundings: shortcut")
    # each of the chapter's categories, and each of its three surroundings kinds, has a task
    categories = " ".join(SCENE_CATEGORIES.values())
    for part in ("target object", "initial distance", "nuisance", "barrier", "shortcut"):
        assert part in categories


def two_phases(novelty):
    env = make_novgrid_env(novelty, size=8, injection_episode=1)
    env.reset(seed=0)
    pre = env.unwrapped.grid.encode(), tuple(env.unwrapped.agent_pos), env.unwrapped.target_kind
    env.reset(seed=0)
    return env.unwrapped, pre


def kind_at(base, cell):
    obj = base.grid.get(*cell)
    return None if obj is None else (obj.type, obj.color)


@pytest.mark.parametrize("novelty, check", [
    ("ObjectSceneTargetMilk", lambda b, pre: b.target_kind == ("key", "blue") and pre[2] == ("ball", "red")),
    ("ObjectSceneTargetButter", lambda b, pre: b.target_kind == ("ball", "yellow")),
    ("ObjectSceneStacked", lambda b, pre: kind_at(b, b.target) == ("box", "grey")
     and (b.grid.get(*b.target).contains.type, b.grid.get(*b.target).contains.color) == ("ball", "red")),
    ("LivingRoomInBasket", lambda b, pre: all(kind_at(b, c) == ("wall", "grey") for c in ((4, 2), (6, 2), (5, 1)))),
    ("LivingRoomFarther", lambda b, pre: tuple(b.agent_pos) == (1, 6) and pre[1] == (3, 2)),
    ("LivingRoomNuisance", lambda b, pre: kind_at(b, (1, 1)) == ("ball", "grey")
     and kind_at(b, (3, 6)) == ("box", "blue")),
    ("SpatialSceneCookies", lambda b, pre: kind_at(b, b.target) == ("key", "purple") == b.target_kind),
    ("SpatialSceneBlocked", lambda b, pre: all(kind_at(b, c) == ("wall", "grey") for c in b.cabinet)),
    ("SpatialSceneCookiesBlocked", lambda b, pre: b.target_kind == ("key", "purple")
     and all(kind_at(b, c) == ("wall", "grey") for c in b.cabinet)),
    ("SpatialSceneUnblocked", lambda b, pre: all(b.grid.get(*c) is None for c in b.cabinet)),
])
def test_each_scene_variant_changes_what_it_claims_and_only_after_injection(novelty, check):
    base, pre = two_phases(novelty)
    assert check(base, pre)
    assert not np.array_equal(base.grid.encode(), pre[0]) or tuple(base.agent_pos) != pre[1] \
        or base.target_kind != pre[2]


def deliver(novelty, carried, phase_episode):
    """Carry ``carried`` into the goal (the agent put right in front of it) in the pre (0) or post (1) phase."""
    env = make_novgrid_env(novelty, size=8, injection_episode=1)
    for _ in range(phase_episode + 1):
        env.reset(seed=0)
    base = env.unwrapped
    gx, gy = base.goal
    base.grid.set(gx - 1, gy, None)
    base.agent_pos, base.agent_dir, base.carrying = (gx - 1, gy), 0, carried
    _, reward, terminated, _, _ = env.step(Actions.forward)
    assert terminated
    return reward


def test_the_basket_pays_only_for_the_target_and_the_target_changes_with_the_novelty():
    assert deliver("ObjectSceneTargetMilk", Ball("red"), 0) > 0.9
    assert deliver("ObjectSceneTargetMilk", Key("blue"), 0) == 0.0
    assert deliver("ObjectSceneTargetMilk", None, 0) == 0.0
    assert deliver("ObjectSceneTargetMilk", Ball("red"), 1) == 0.0
    assert deliver("ObjectSceneTargetMilk", Key("blue"), 1) > 0.9
    assert deliver("SpatialSceneCookies", Key("purple"), 1) > 0.9


@pytest.mark.parametrize("scene", sorted(SCENE_ENVS))
def test_a_scene_has_the_five_actions_its_task_needs_and_refuses_others(scene):
    env = SCENE_ENVS[scene][0]()
    env.reset(seed=0)
    assert env.action_space == gym.spaces.Discrete(5)
    assert [a.name for a in SCENE_ACTIONS] == ["left", "right", "forward", "pickup", "toggle"]
    direction = env.agent_dir
    env.step(SCENE_ACTIONS.index(Actions.right))   # index 1 is MiniGrid's right turn
    assert env.agent_dir == (direction + 1) % 4
    for bad in (5, 6, -1):   # MiniGrid's toggle and done, and a negative index
        with pytest.raises(ValueError, match=r"0\.\.4 \(left, right, forward, pickup, toggle\), got"):
            env.step(bad)


def test_a_scene_never_drops_what_it_carries():
    # MiniGrid's drop is not a scene action: no action sequence empties the agent's hands once it holds the target
    env = make_novgrid_env("SpatialSceneBlocked", size=8, injection_episode=1)
    env.reset(seed=0)
    base = env.unwrapped
    base.carrying = Ball("green")
    rng = np.random.default_rng(0)
    for _ in range(200):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            break
        assert base.carrying is not None


def test_the_covered_target_is_uncovered_by_toggling_its_box():
    env = make_novgrid_env("ObjectSceneStacked", size=8, injection_episode=0)
    env.reset(seed=0)
    base = env.unwrapped
    x, y = base.target
    base.agent_pos, base.agent_dir = (x, y + 1), 3
    assert concept_values(env)["see_box_grey"] and not concept_values(env)["see_ball_red"]
    env.step(SCENE_ACTIONS.index(Actions.toggle))
    assert kind_at(base, base.target) == ("ball", "red")
    assert concept_values(env)["see_ball_red"]
    env.step(SCENE_ACTIONS.index(Actions.pickup))
    assert concept_values(env)["carry_ball_red"]


def test_a_runspec_names_a_scene_task_like_any_novgrid_task():
    from otta_lib.experiments.spec import RunSpec

    spec = RunSpec("cbwm", "SpatialSceneUnblocked", 8, 100, 100, agent="cbwm",
                   agent_kwargs={"preset": "smoke", "observation": "pixels"})
    assert spec.env == "SpatialSceneBlocked" and spec.env_id == "NovGrid/SpatialSceneUnblocked-8x8-v0"
    with pytest.raises(ValueError, match=r"SpatialScene needs size == 8"):
        RunSpec("cbwm", "SpatialSceneBlocked", 7, 100, 100)
