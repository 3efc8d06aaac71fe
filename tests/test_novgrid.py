"""NovGrid: every registered id, every novelty's behaviour, injection exactness, symbolic state, bad input."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from minigrid.core.actions import Actions
from minigrid.core.world_object import Door, Goal, Key, Lava, Wall

import otta_lib  # noqa: F401  (registers the ids)
from otta_lib.novgrid import (EXEMPLARS, NOVELTIES, KeyedDoor, NoveltyInjection, make_base_env, make_novgrid_env,
                              registered_ids)
from otta_lib.schedule import InjectionPoint

IDS = registered_ids()
PRE_ONLY = 10**9


# ----------------------------------------------------------------------------- helpers
def unwrapped(env):
    return env.unwrapped


def two_phase_env(novelty, env=None, size=8, **kwargs):
    """An env whose first episode is the source task and second the target task."""
    return make_novgrid_env(novelty, env, size, injection_episode=1, **kwargs)


def find(base, kind):
    return [((x, y), c) for y in range(base.grid.height) for x in range(base.grid.width)
            if isinstance(c := base.grid.get(x, y), kind)]


def place_agent(base, pos, direction, carrying=None):
    base.agent_pos, base.agent_dir, base.carrying = tuple(pos), direction, carrying


def door_and_approach(base):
    """The door's cell, and an agent pose just left of it facing it, with that cell cleared."""
    (dx, dy), door = find(base, Door)[0]
    base.grid.set(dx - 1, dy, None)
    return (dx, dy), door, (dx - 1, dy)


def trajectory(env, seed, steps=60):
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [(obs["image"].tobytes(), info["phase"])]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(int(rng.integers(env.action_space.n)))
        out.append((obs["image"].tobytes(), r, term, trunc, info["phase"]))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs["image"].tobytes(), info["phase"]))
    return out


# ----------------------------------------------------------------------------- registry and checker
def test_catalogue_has_the_eleven_exemplars_with_their_coordinates():
    assert EXEMPLARS == ("GoalLocationChange", "DoorLockToggle", "DoorKeyChange", "DoorNumKeys", "ImperviousToLava",
                         "ActionRepetition", "ColorRestriction", "ActionRadius", "TransitionDeterminism",
                         "Burdening", "ForwardMovementSpeed")
    coords = {n.name: (n.category, n.arity, n.solution_change) for n in NOVELTIES.values()}
    # Table 3.1, cell by cell
    assert coords["DoorLock"] == ("object", "unary", "barrier")
    assert coords["GoalLocationChange"] == ("object", "unary", "delta")
    assert coords["DoorUnlock"] == ("object", "unary", "shortcut")
    assert coords["DoorNumKeys"] == ("object", "non-unary", "barrier")
    assert coords["DoorKeyChange"] == ("object", "non-unary", "delta")
    assert coords["ImperviousToLava"] == ("object", "non-unary", "shortcut")
    assert coords["ActionRepetition"] == ("action", "unary", "barrier")
    assert coords["ColorRestriction"] == ("action", "unary", "delta")
    assert coords["ActionRadius"] == ("action", "unary", "shortcut")
    assert coords["TransitionDeterminism"] == ("action", "non-unary", "barrier")
    assert coords["Burdening"] == ("action", "non-unary", "delta")
    assert coords["ForwardMovementSpeed"] == ("action", "non-unary", "shortcut")


def test_every_novelty_is_registered_and_ids_are_in_the_namespace():
    assert {i.split("/")[1].split("-")[0] for i in IDS} == set(NOVELTIES)
    assert "NovGrid/DoorKeyChange-6x6-v0" in IDS and "NovGrid/LavaProof-8x8-v0" in IDS
    assert all(i in gym.registry for i in IDS)


@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")
@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("injection_episode", [PRE_ONLY, 0], ids=["before", "after"])
def test_env_checker(env_id, injection_episode):
    env = gym.make(env_id, injection_episode=injection_episode).env.env  # under gymnasium's own checker wrappers
    assert isinstance(env, NoveltyInjection)
    check_env(env, skip_render_check=True)
    _, info = env.reset(seed=1)
    assert info["phase"] == ("pre" if injection_episode else "post")


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_trajectory_through_the_injection(env_id):
    def make():
        return gym.make(env_id, injection_step=25, max_steps=20)
    a, b = trajectory(make(), seed=3), trajectory(make(), seed=3)
    assert a == b
    assert {t[-1] for t in a} == {"pre", "post"}


# ----------------------------------------------------------------------------- behaviour, one test per novelty
def test_goal_location_change():
    env = two_phase_env("GoalLocationChange", size=6)
    for phase, expected in (("pre", (4, 4)), ("post", (4, 1))):
        _, info = env.reset(seed=0)
        assert info["phase"] == phase
        assert [p for p, _ in find(unwrapped(env), Goal)] == [expected]


@pytest.mark.parametrize("novelty, locked_before", [("DoorLock", False), ("DoorUnlock", True)])
def test_door_lock_toggle(novelty, locked_before):
    env = two_phase_env(novelty)
    for locked in (locked_before, not locked_before):
        env.reset(seed=0)
        base = unwrapped(env)
        _, door, pose = door_and_approach(base)
        assert door.is_locked == locked
        place_agent(base, pose, 0)
        env.step(Actions.toggle)  # no key in hand
        assert door.is_open == (not locked)
        if locked:
            place_agent(base, pose, 0, carrying=Key("yellow"))
            env.step(Actions.toggle)
            assert door.is_open


def test_door_key_change_old_key_stops_working_new_one_opens():
    env = two_phase_env("DoorKeyChange")
    for opening, other in (("yellow", "blue"), ("blue", "yellow")):
        env.reset(seed=0)
        base = unwrapped(env)
        assert sorted(k.color for _, k in find(base, Key)) == ["blue", "yellow"]
        _, door, pose = door_and_approach(base)
        assert door.color == "yellow"  # the door looks the same in both phases
        place_agent(base, pose, 0, carrying=Key(other))
        env.step(Actions.toggle)
        assert door.is_locked and not door.is_open
        place_agent(base, pose, 0, carrying=Key(opening))
        env.step(Actions.toggle)
        assert door.is_open


def test_door_num_keys_one_key_no_longer_suffices():
    env = two_phase_env("DoorNumKeys")
    env.reset(seed=0)
    base = unwrapped(env)
    assert len(find(base, Key)) == 1
    _, door, pose = door_and_approach(base)
    place_agent(base, pose, 0, carrying=Key("yellow"))
    env.step(Actions.toggle)
    assert door.is_open and base.carrying is not None  # MiniGrid: one key, kept

    env.reset(seed=0)
    base = unwrapped(env)
    assert len(find(base, Key)) == 2
    _, door, pose = door_and_approach(base)
    place_agent(base, pose, 0, carrying=Key("yellow"))
    env.step(Actions.toggle)
    assert door.is_locked and base.carrying is None  # the first key is used up, the door still locked
    place_agent(base, pose, 0, carrying=Key("yellow"))
    env.step(Actions.toggle)
    assert door.is_open


def _face_lava(base):
    """Put the agent right above a lava cell, facing down (LavaShortcutMaze: the lava row)."""
    (lx, ly), _ = find(base, Lava)[-1]
    base.grid.set(lx, ly - 1, None)
    place_agent(base, (lx, ly - 1), 1)
    return lx, ly


@pytest.mark.parametrize("novelty, env_name, terminal_before", [
    ("LavaProof", None, True), ("LavaHurts", None, False), ("ImperviousToLava", "LavaShortcutMaze", True),
    ("LavaNotSafe", "LavaShortcutMaze", False)])
def test_lava_terminality(novelty, env_name, terminal_before):
    env = two_phase_env(novelty, env_name)
    for terminal in (terminal_before, not terminal_before):
        env.reset(seed=0)
        base = unwrapped(env)
        lava = _face_lava(base)
        _, reward, terminated, _, _ = env.step(Actions.forward)
        assert tuple(base.agent_pos) == lava and reward == 0
        assert terminated == terminal
        assert isinstance(base.grid.get(*lava), Lava)  # the lava is still there
        if not terminal:  # and the agent walks on, to the goal below
            _, reward, terminated, _, _ = env.step(Actions.forward)
            assert terminated and reward > 0


def test_crossing_barrier_walls_become_lava():
    env = two_phase_env("CrossingBarrier", size=9)
    env.reset(seed=0)
    base = unwrapped(env)
    interior = [p for p, _ in find(base, Wall) if 0 < p[0] < 8 and 0 < p[1] < 8]
    assert interior and not find(base, Lava)
    env.reset(seed=0)  # the same seed gives the same crossing layout
    base = unwrapped(env)
    assert sorted(p for p, _ in find(base, Lava)) == sorted(interior)
    x, y = interior[0]
    neighbours = [(x - 1, y, 0), (x, y - 1, 1), (x + 1, y, 2), (x, y + 1, 3)]
    ax, ay, d = next((ax, ay, d) for ax, ay, d in neighbours if base.grid.get(ax, ay) is None)
    place_agent(base, (ax, ay), d)
    _, _, terminated, _, _ = env.step(Actions.forward)
    assert terminated


def _key_ahead(base, distance, color="yellow"):
    """Agent at (1, 1) facing down, a key ``distance`` cells below, free cells in between (DoorKey's left column)."""
    for y in range(1, base.grid.height - 1):
        cell = base.grid.get(1, y)
        if cell is not None and cell.can_pickup():
            base.grid.set(1, y, None)
    key = Key(color)
    base.put_obj(key, 1, 1 + distance)
    place_agent(base, (1, 1), 1)
    return key


def test_action_repetition_pickup_needs_two_commands():
    env = two_phase_env("ActionRepetition")
    env.reset(seed=0)
    key = _key_ahead(unwrapped(env), 1)
    env.step(Actions.pickup)
    assert unwrapped(env).carrying is key
    env.reset(seed=0)
    base = unwrapped(env)
    key = _key_ahead(base, 1)
    env.step(Actions.pickup)
    assert base.carrying is None
    env.step(Actions.left)  # breaks the repetition
    env.step(Actions.right)
    env.step(Actions.pickup)
    assert base.carrying is None
    env.step(Actions.pickup)
    assert base.carrying is key


def test_color_restriction_yellow_only_then_blue_only():
    env = two_phase_env("ColorRestriction")
    for allowed, forbidden in (("yellow", "blue"), ("blue", "yellow")):
        env.reset(seed=0)
        base = unwrapped(env)
        _key_ahead(base, 1, forbidden)
        env.step(Actions.pickup)
        assert base.carrying is None
        key = _key_ahead(base, 1, allowed)
        env.step(Actions.pickup)
        assert base.carrying is key


def test_action_radius_picks_from_two_cells_away():
    env = two_phase_env("ActionRadius")
    env.reset(seed=0)
    base = unwrapped(env)
    _key_ahead(base, 2)
    env.step(Actions.pickup)
    assert base.carrying is None
    env.reset(seed=0)
    base = unwrapped(env)
    key = _key_ahead(base, 2)
    env.step(Actions.pickup)
    assert base.carrying is key and base.grid.get(1, 3) is None


def test_transition_determinism_diverges_at_the_configured_rate():
    env = make_novgrid_env("TransitionDeterminism", size=6, injection_episode=1)
    env.reset(seed=0)
    replaced = []
    for _ in range(300):  # the source task: deterministic
        *_, term, trunc, info = env.step(Actions.left)
        assert "action_replaced" not in info
        if term or trunc:
            break
    env.reset(seed=0)
    base = unwrapped(env)
    base.max_steps = 10**6
    for _ in range(4000):
        direction = base.agent_dir
        *_, info = env.step(Actions.left)
        replaced.append(info["action_replaced"])
        if not info["action_replaced"]:
            assert base.agent_dir == (direction - 1) % 4
        base.agent_pos = (1, 1) if base.grid.get(1, 1) is None else base.agent_pos
    rate = np.mean(replaced)
    assert abs(rate - 0.2) < 4 * np.sqrt(0.2 * 0.8 / 4000), rate


def _clear_row(base, y):
    for x in range(1, base.grid.width - 1):
        base.grid.set(x, y, None)


def test_forward_movement_speed_moves_two_cells_in_one_step():
    env = two_phase_env("ForwardMovementSpeed", env="DoorKey", size=8)
    for cells in (1, 2):
        env.reset(seed=0)
        base = unwrapped(env)
        _clear_row(base, 1)
        place_agent(base, (1, 1), 0)
        count = base.step_count
        env.step(Actions.forward)
        assert tuple(base.agent_pos) == (1 + cells, 1) and base.step_count == count + 1
    place_agent(base, (5, 1), 0)  # one free cell before the wall: stops there
    env.step(Actions.forward)
    assert tuple(base.agent_pos) == (6, 1)


def test_burdening_fast_when_empty_slow_when_carrying():
    env = two_phase_env("Burdening")
    for empty_cells, carrying_every in ((1, 1), (2, 2)):
        env.reset(seed=0)
        base = unwrapped(env)
        _clear_row(base, 1)
        place_agent(base, (1, 1), 0)
        env.step(Actions.forward)
        assert tuple(base.agent_pos) == (1 + empty_cells, 1)
        place_agent(base, (1, 1), 0, carrying=Key("yellow"))
        moved = []
        for _ in range(4):
            before = base.agent_pos[0]
            env.step(Actions.forward)
            moved.append(base.agent_pos[0] - before)
        assert moved == ([1, 1, 1, 1] if carrying_every == 1 else [0, 1, 0, 1])


# Novelties whose source task is itself not MiniGrid's default (an unlocked door, yellow-only, safe lava).
SOURCE_DIFFERS_FROM_MINIGRID = {"DoorLock", "ColorRestriction", "LavaHurts", "LavaNotSafe"}


@pytest.mark.parametrize("name", sorted(NOVELTIES))
def test_nothing_changes_before_the_injection_point(name):
    """Before injection an env plays exactly like its bare base env -- unless its source task is meant to differ."""
    env_name, size = NOVELTIES[name].default_env, novelty_size(NOVELTIES[name].default_env)
    wrapped = make_novgrid_env(name, size=size, injection_episode=PRE_ONLY, max_steps=40)
    base = make_base_env(env_name, size, max_steps=40)
    rng = np.random.default_rng(0)
    wrapped.reset(seed=5)
    base.reset(seed=5)
    same = True
    for _ in range(2000):
        a = int(rng.integers(wrapped.action_space.n))
        o1, r1, t1, u1, _ = wrapped.step(a)
        o2, r2, t2, u2, _ = base.step(a)
        if not (np.array_equal(o1["image"], o2["image"]) and (r1, t1, u1) == (r2, t2, u2)):
            same = False
            break
        if t1 or u1:
            wrapped.reset()
            base.reset()
    assert same == (name not in SOURCE_DIFFERS_FROM_MINIGRID)


def novelty_size(env_name):
    return {"LavaMaze": 9, "SimpleCrossing": 9}.get(env_name, 8)


# ----------------------------------------------------------------------------- sequences and phases
def test_a_sequence_of_novelties_each_with_its_own_point():
    env = NoveltyInjection(make_base_env("LavaShortcutMaze", 8), ["LavaProof", "LavaHurts"],
                           [InjectionPoint(episode=1), InjectionPoint(episode=2)])
    phases, terminal = [], []
    for _ in range(3):
        _, info = env.reset(seed=0)
        phases.append(info["phase"])
        _face_lava(unwrapped(env))
        terminal.append(env.step(Actions.forward)[2])
    assert phases == ["pre", "post1", "post2"]
    assert terminal == [True, False, True]


def test_the_phase_never_changes_mid_episode():
    env = make_novgrid_env("LavaProof", size=8, injection_step=5)
    env.reset(seed=0)
    phases = set()
    for _ in range(40):
        *_, term, trunc, info = env.step(Actions.left)
        phases.add(info["phase"])
        assert not (term or trunc)
    assert phases == {"pre"}
    assert env.reset()[1]["phase"] == "post"


# ----------------------------------------------------------------------------- symbolic state
def test_symbolic_state_dict_and_vector():
    env = two_phase_env("DoorNumKeys")
    env.reset(seed=0)
    layout = env.symbolic_layout
    # the second key appears only after injection, but the vector has its slot from the start
    assert sum(kind == ("key", "yellow") for kind in layout.slots) == 2
    v0 = env.symbolic_features()
    assert v0.shape == (layout.size,) and v0.dtype == np.int32 and len(layout.names) == layout.size
    state = env.symbolic_state()
    assert (state["agent"]["x"], state["agent"]["y"]) == tuple(unwrapped(env).agent_pos)
    assert {(o["type"], o["color"]) for o in state["objects"]} == {("key", "yellow"), ("door", "yellow"),
                                                                   ("goal", "green")}
    assert [o["state"] for o in state["objects"] if o["type"] == "door"] == [2]  # locked
    names = dict(zip(layout.names, v0))
    assert names["key_yellow_1_x"] == -1  # absent before injection
    env.reset(seed=0)
    v1 = env.symbolic_features()
    assert v1.shape == v0.shape and dict(zip(layout.names, v1))["key_yellow_1_x"] >= 0
    # deterministic: the same state gives the same vector
    assert np.array_equal(v1, env.symbolic_features())


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kwargs, match", [
    ({"novelty": "NoSuchNovelty"}, "unknown novelty 'NoSuchNovelty'; allowed"),
    ({"novelty": "DoorKeyChange", "env": "NoSuchEnv"}, "unknown NovGrid base env 'NoSuchEnv'; allowed"),
    ({"novelty": "DoorKeyChange", "injection_episode": -1}, "non-negative integer, got -1"),
    ({"novelty": "DoorKeyChange", "injection_episode": 2.5}, "non-negative integer, got 2.5"),
    ({"novelty": "DoorKeyChange", "injection_step": "10"}, "non-negative integer, got '10'"),
    ({"novelty": "DoorKeyChange", "injection_step": True}, "non-negative integer, got True"),
    ({"novelty": "DoorKeyChange", "injection_step": 1, "injection_episode": 1}, "exactly one of"),
    ({"novelty": "DoorKeyChange", "env": "Empty"}, "DoorKeyChange cannot apply to EmptyEnv.*locked door"),
    ({"novelty": "DoorKeyChange", "env": "DoorKey"}, "no key of that colour; keys: \\['yellow'\\]"),
    ({"novelty": "LavaProof", "env": "DoorKey"}, "LavaProof cannot apply to DoorKeyEnv.*lava"),
    ({"novelty": "CrossingBarrier", "env": "Empty"}, "needs interior walls"),
    ({"novelty": "LavaMaze", "env": "LavaMaze"}, "unknown novelty"),
    ({"novelty": "LavaProof", "env": "LavaMaze", "size": 8}, "odd size >= 5 and size <= 64, got size=8"),
    ({"novelty": "DoorKeyChange", "size": 5}, "TwoKeyDoorKey needs size >= 6 and size <= 64, got size=5"),
    ({"novelty": "DoorKeyChange", "env": "DoorKey", "size": 10**6}, "DoorKey needs size >= 5 and size <= 64, got size=1000000"),
])
def test_bad_input_is_a_clear_value_error(kwargs, match):
    kwargs = {"size": 8, "injection_episode": 3, **kwargs} if not ({"injection_step"} & set(kwargs)) else \
        {"size": 8, **kwargs}
    with pytest.raises(ValueError, match=match):
        make_novgrid_env(**kwargs)


def test_wrapping_outside_an_observation_wrapper_is_refused():
    from minigrid.wrappers import ImgObsWrapper
    with pytest.raises(ValueError, match="before any observation wrapper"):
        NoveltyInjection(ImgObsWrapper(make_base_env("DoorKey", 5)), "DoorNumKeys", InjectionPoint(episode=1))


def test_keyed_door_encodes_like_a_minigrid_door():
    door = KeyedDoor("yellow", is_locked=True, key_colors={"blue"})
    assert door.encode() == Door("yellow", is_locked=True).encode()


@pytest.mark.parametrize("novelty", ["GoalLocationChange", "DoorNumKeys", "DoorKeyChange"])
@pytest.mark.parametrize("size", [6, 8])
def test_grid_novelties_apply_on_every_layout(novelty, size):
    """Random layouts (door and key positions) never leave a grid novelty unable to apply."""
    env = make_novgrid_env(novelty, size=size, injection_episode=0)
    for seed in range(200):
        env.reset(seed=seed)


@pytest.mark.parametrize("rule_name, bad", [("PickupCommands", 0), ("PickupRadius", 1.5), ("ForwardCells", True),
                                            ("DoorKeysRequired", -2), ("ActionNoise", 1.5), ("Burden", (2,)),
                                            ("GoalPosition", "somewhere")])
def test_bad_rule_settings_are_refused(rule_name, bad):
    from otta_lib.novgrid import rules
    from otta_lib.novgrid.catalogue import Novelty
    custom = Novelty("Custom", "action", "unary", "delta", "a bad setting", getattr(rules, rule_name)(),
                     getattr(rules, rule_name).default if rule_name != "GoalPosition" else "default", bad, "DoorKey")
    with pytest.raises(ValueError, match=f"{rule_name}.*{re.escape(repr(bad))}"):
        make_novgrid_env(custom, "DoorKey", 6, injection_episode=1)


def test_ontology_coordinates_are_validated():
    from otta_lib.novgrid import rules
    from otta_lib.novgrid.catalogue import Novelty
    with pytest.raises(ValueError, match="solution_change='sideways' is not one of"):
        Novelty("Custom", "object", "unary", "sideways", "", rules.ForwardCells(), 1, 2, "DoorKey")


def test_an_injection_point_is_required_and_vector_modes_are_checked():
    from otta_lib.novgrid import make_novgrid_vec_env
    with pytest.raises(ValueError, match="give exactly one of injection=, injection_episode= or injection_step="):
        gym.make("NovGrid/DoorKeyChange-6x6-v0")
    with pytest.raises(ValueError, match="unknown vectorization_mode 'threads'; allowed: \\['async', 'sync'\\]"):
        make_novgrid_vec_env("DoorKeyChange", 2, size=6, injection_episode=1, vectorization_mode="threads")
    with pytest.raises(ValueError, match="num_envs must be a positive int, got 0"):
        make_novgrid_vec_env("DoorKeyChange", 0, size=6, injection_episode=1)


def test_a_deep_copy_of_a_wrapped_env_is_independent():
    import copy
    env = make_novgrid_env("CrossingBarrier", size=9, injection_episode=0)
    env.reset(seed=0)
    twin = copy.deepcopy(env)
    twin.reset(seed=1)
    assert unwrapped(twin) is not unwrapped(env) and find(unwrapped(twin), Lava)
    assert np.array_equal(env.reset(seed=0)[0]["image"], make_novgrid_env(
        "CrossingBarrier", size=9, injection_episode=0).reset(seed=0)[0]["image"])


def test_wrapping_the_same_env_twice_is_refused():
    env = make_novgrid_env("DoorNumKeys", size=6, injection_episode=1)
    with pytest.raises(ValueError, match="already wrapped by NoveltyInjection"):
        NoveltyInjection(env.unwrapped, "GoalLocationChange", InjectionPoint(episode=1))


@pytest.mark.parametrize("novelty", ["DoorKeyChange", "DoorNumKeys", "LavaProof", "CrossingBarrier"])
def test_features_render_back_into_the_same_observation(novelty):
    import copy

    from otta_lib.novgrid.symbolic import apply_features, objects_of
    env = make_novgrid_env(novelty, size=novelty_size(NOVELTIES[novelty].default_env), injection_episode=2)
    rng = np.random.default_rng(0)
    for episode in range(3):
        env.reset(seed=episode)
        for _ in range(60):
            vec = env.symbolic_features()
            twin = copy.deepcopy(env.unwrapped)
            for (x, y), _ in objects_of(twin):
                twin.grid.set(x, y, None)  # start from terrain only
            apply_features(twin, env.symbolic_layout, vec)
            assert np.array_equal(twin.gen_obs()["image"], env.unwrapped.gen_obs()["image"])
            assert np.array_equal(env.symbolic_layout.features(twin), vec)
            *_, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
            if term or trunc:
                break


@pytest.mark.parametrize("novelty", ["DoorKeyChange", "ColorRestriction", "DoorNumKeys"])
@pytest.mark.parametrize("injection_episode", [PRE_ONLY, 0], ids=["before", "after"])
def test_key_and_door_tasks_are_solvable_before_and_after(novelty, injection_episode):
    """A breadth-first search finds the goal on every layout tried: no key can wall off the other or the door."""
    from planning import plan
    size = 5 if novelty == "DoorNumKeys" else 6
    env = make_novgrid_env(novelty, size=size, injection_episode=injection_episode)
    for seed in range(3):
        env.reset(seed=seed)
        assert plan(env) is not None, (novelty, size, seed)
