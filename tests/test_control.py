"""Tests for otta_lib.control: dm_control physics novelties as gymnasium environments.

Episodes are cut to a few control steps with ``time_limit`` so the whole file runs in well under a minute.
"""

import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import otta_lib.control as control
from otta_lib.control import NOVELTIES, NovControlEnv, make_control_env, registered_ids
from otta_lib.control.domains import ScaledStandWalker
from otta_lib.control.env import mt19937_seed
from otta_lib.schedule import InjectionPoint
from otta_lib.vector import GymVecNoveltyInjection, SB3VecNoveltyInjection

# Short episodes per domain: a handful of control steps each (walker 0.025 s, quadruped 0.02 s, cartpole 0.01 s).
SHORT = {"walker": 0.1, "quadruped": 0.08, "cartpole": 0.05}
NEVER = InjectionPoint(episode=10**9)
AT_ONCE = InjectionPoint(episode=0)


def short_env(name, injection, **kwargs) -> NovControlEnv:
    return make_control_env(name, injection, time_limit=SHORT[NOVELTIES[name].domain], **kwargs)


def run_episode(env, seed, action_seed=0):
    """Seeded reset plus seeded random actions to the end; returns (observations, rewards, last info)."""
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    observations, rewards = [obs], []
    while True:
        action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            return np.array(observations), np.array(rewards), info


# --- registration ----------------------------------------------------------------------------------------------


def test_every_catalogue_novelty_is_registered_once():
    ids = registered_ids()
    assert ids == [f"NovControl/{name}-v0" for name in NOVELTIES]
    assert len(ids) == 10
    for env_id in ids:
        assert env_id in gym.registry
    control.register_all()  # a second registration is a no-op, not gymnasium's re-registration warning/error
    assert registered_ids() == ids


def test_mujoco_gl_is_set_headless():
    assert os.environ.get("MUJOCO_GL")


def test_novelties_are_declarative_with_ontology():
    for novelty in NOVELTIES.values():
        assert (novelty.category, novelty.arity, novelty.solution_change) == ("object", "unary", "delta")
        assert novelty.edit.element and novelty.edit.attribute and novelty.edit.names
    assert NOVELTIES["WalkerThighIncrease"].values == (0.175, 0.3)
    assert NOVELTIES["WalkerThighDecrease"].values == (0.3, 0.175)
    assert NOVELTIES["QuadrupedTorsoDensityIncrease"].values == (1000.0, 2000.0)
    assert NOVELTIES["CartpolePoleLengthDecrease"].values == (2.0, 1.0)
    assert NOVELTIES["CartpolePoleLengthIncrease"].default_task == "swingup"
    balance = NOVELTIES["CartpoleBalancePoleLengthIncrease"]
    assert (balance.domain, balance.default_task, balance.values) == ("cartpole", "balance", (1.0, 4.0))
    back = NOVELTIES["CartpoleBalancePoleLengthDecrease"]
    assert (back.domain, back.default_task, back.values) == ("cartpole", "balance", (4.0, 1.0))


# --- gymnasium's checker, before and after injection -----------------------------------------------------------


# dm_control observations are unbounded, and the quadruped's actuator ranges are the suite's: both intended.
@pytest.mark.filterwarnings("ignore:.*Box observation space m..imum value is")
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
@pytest.mark.parametrize("env_id", registered_ids())
@pytest.mark.parametrize("when", ["before", "after"])
def test_check_env(env_id, when):
    name = env_id.split("/")[1].removesuffix("-v0")
    injection = NEVER if when == "before" else AT_ONCE
    env = gym.make(env_id, injection=injection, time_limit=SHORT[NOVELTIES[name].domain])
    check_env(env.unwrapped, skip_render_check=True)
    _, info = env.reset(seed=0)
    assert info["phase"] == ("pre" if when == "before" else "post")
    assert info["novelty_value"] == NOVELTIES[name].values[0 if when == "before" else 1]
    env.close()


# --- the compiled physics has the novelty ----------------------------------------------------------------------


def _walker_geometry(env):
    model = env.physics.named.model
    return {
        "thigh": [float(model.geom_size[f"{side}_thigh", 1]) for side in ("left", "right")],
        "thigh_z": [float(model.geom_pos[f"{side}_thigh", "z"]) for side in ("left", "right")],
        "leg_z": [float(model.body_pos[f"{side}_leg", "z"]) for side in ("left", "right")],
        "torso_z": float(model.body_pos["torso", "z"]),
        "stand_height": env.dm_env.task.stand_height,
    }


@pytest.mark.parametrize("name", [n for n in NOVELTIES if n.startswith("Walker")])
def test_walker_thigh_length_changes_at_injection(name):
    before, after = NOVELTIES[name].values
    env = short_env(name, InjectionPoint(episode=2))
    for episode, length in enumerate([before, before, after, after]):
        run_episode(env, seed=episode)
        geometry = _walker_geometry(env)
        assert geometry["thigh"] == pytest.approx([length, length])
        assert geometry["thigh_z"] == pytest.approx([-length, -length])
        # The leg hangs from the knee at the thigh's end (stock: leg body at -0.7 for half-length 0.225).
        assert geometry["leg_z"] == pytest.approx([-(2 * length + 0.25)] * 2)
        assert geometry["torso_z"] == pytest.approx(1.3 + 2 * (length - 0.225))
        assert geometry["stand_height"] == pytest.approx(1.2 * geometry["torso_z"] / 1.3)

        # Still one connected body: at the zero pose the knee sits at the thigh capsule's lower end and the
        # foot rests on the floor, whatever the thigh length.
        physics = env.physics
        with physics.reset_context():
            physics.data.qpos[:] = 0
        data, model = physics.named.data, physics.named.model
        for side in ("left", "right"):
            thigh_end = data.geom_xpos[f"{side}_thigh", "z"] - length
            assert data.xanchor[f"{side}_knee", "z"] == pytest.approx(thigh_end)
            foot_bottom = data.geom_xpos[f"{side}_foot", "z"] - model.geom_size[f"{side}_foot", 0]
            assert foot_bottom == pytest.approx(0.0, abs=1e-9)


def test_walker_stock_reward_is_the_suites():
    from dm_control.suite import walker

    env = make_control_env("WalkerThighIncreaseFromStock", NEVER, time_limit=0.1)
    env.reset(seed=3)
    task = env.dm_env.task
    assert isinstance(task, ScaledStandWalker) and task.stand_height == pytest.approx(walker._STAND_HEIGHT)
    stock = walker.PlanarWalker(move_speed=walker._WALK_SPEED)
    for _ in range(4):
        env.step(env.action_space.sample())
        assert task.get_reward(env.physics) == pytest.approx(stock.get_reward(env.physics))


@pytest.mark.parametrize("name", ["QuadrupedTorsoDensityIncrease", "QuadrupedTorsoDensityDecrease"])
def test_quadruped_torso_mass_follows_density(name):
    before, after = NOVELTIES[name].values
    env = short_env(name, InjectionPoint(step=5))
    run_episode(env, seed=0)  # 4 steps: not yet past step 5
    pre = env.physics.model.body_mass.copy()
    pre_torso = env.physics.named.model.body_mass["torso"]
    run_episode(env, seed=1)  # starts after 4 steps: still pre
    assert env.physics.named.model.body_mass["torso"] == pre_torso
    run_episode(env, seed=2)  # starts after 8 steps: post
    post = env.physics.model.body_mass
    torso = env.physics.model.body("torso").id
    assert post[torso] / pre[torso] == pytest.approx(after / before)
    # Stock density 1000 on an ellipsoid of semi-axes .3 .27 .2: mass = density * 4/3 pi abc.
    assert post[torso] == pytest.approx(after * 4 / 3 * np.pi * 0.3 * 0.27 * 0.2)
    others = np.arange(len(post)) != torso
    np.testing.assert_allclose(post[others], pre[others])


@pytest.mark.parametrize("name", [n for n in NOVELTIES if n.startswith("Cartpole")])
def test_cartpole_pole_length_changes(name):
    before, after = NOVELTIES[name].values
    env = short_env(name, InjectionPoint(episode=1))
    for length in (before, after):
        run_episode(env, seed=0)
        model = env.physics.named.model
        assert model.geom_size["pole_1", 1] == pytest.approx(length / 2)  # capsule half-length
        assert model.geom_pos["pole_1", "z"] == pytest.approx(length / 2)
        assert model.body_mass["pole_1"] == pytest.approx(0.1)  # the suite fixes the pole's mass


@pytest.mark.parametrize("task", ["balance", "balance_sparse", "swingup", "swingup_sparse"])
def test_cartpole_tasks_are_the_suites(task):
    """Before injection (stock pole) every cartpole task replays the suite's own constructor exactly."""
    from dm_control import suite

    env = make_control_env("CartpoleBalancePoleLengthIncrease", NEVER, task=task, time_limit=0.05)
    stock = suite.load("cartpole", task, task_kwargs={"random": 11, "time_limit": 0.05})
    obs, _ = env.reset(seed=11)
    timestep = stock.reset()
    np.testing.assert_allclose(obs, np.concatenate([timestep.observation[k] for k in ("position", "velocity")]),
                               rtol=1e-6)
    rng = np.random.default_rng(0)
    while not timestep.last():
        action = rng.uniform(-1, 1, 1).astype(np.float32)
        timestep = stock.step(action)
        _, reward, *_ = env.step(action)
        assert reward == pytest.approx(timestep.reward)
    assert env.dm_env.task._swing_up == task.startswith("swingup")
    assert env.dm_env.task._sparse == task.endswith("sparse")


def test_balance_starts_upright_before_and_after_injection():
    """Balance starts within 0.034 rad of upright with either pole; swing-up starts with the pole hanging down."""
    before, after = NOVELTIES["CartpoleBalancePoleLengthIncrease"].values
    env = short_env("CartpoleBalancePoleLengthIncrease", InjectionPoint(episode=5))
    for episode in range(10):
        env.reset(seed=episode)
        assert env.novelty_value == (before if episode < 5 else after)
        assert env.physics.pole_angle_cosine()[0] > np.cos(0.035)
        assert abs(env.physics.cart_position()) <= 0.1
    swingup = short_env("CartpolePoleLengthIncrease", NEVER)
    swingup.reset(seed=0)
    assert swingup.physics.pole_angle_cosine()[0] < -0.99


def test_nothing_changes_before_injection_and_physics_is_rebuilt_once():
    env = short_env("CartpolePoleLengthIncrease", InjectionPoint(episode=3))
    physics = []
    for episode in range(5):
        _, info = env.reset(seed=episode)
        physics.append(env.physics)
        assert info["novelty_phase"] == (0 if episode < 3 else 1)
        assert env.physics.named.model.geom_size["pole_1", 1] == pytest.approx(0.5 if episode < 3 else 1.0)
    assert physics[0] is physics[1] is physics[2]
    assert physics[3] is physics[4] and physics[3] is not physics[0]


def test_phase_never_changes_mid_episode():
    env = short_env("WalkerThighIncrease", InjectionPoint(step=2))
    env.reset(seed=0)
    for _ in range(4):
        _, _, _, _, info = env.step(env.action_space.sample())
        assert info["phase"] == "pre" and info["novelty_phase"] == 0
    assert env.reset(seed=0)[1]["phase"] == "post"


def test_sequence_of_novelties_with_repeated_value_reuses_physics():
    env = make_control_env(
        "WalkerThighIncreaseFromStock",
        [InjectionPoint(episode=1), InjectionPoint(episode=2), {"episode": 3}],
        values=(0.225, 0.3, 0.175, 0.225),
        time_limit=0.05,
    )
    seen = []
    for episode in range(4):
        _, info = env.reset(seed=episode)
        seen.append((info["phase"], env.physics.named.model.geom_size["left_thigh", 1], env.physics))
    assert [s[0] for s in seen] == ["pre", "post1", "post2", "post3"]
    assert [s[1] for s in seen] == pytest.approx([0.225, 0.3, 0.175, 0.225])
    assert seen[3][2] is seen[0][2]


# --- episodes and seeding --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["WalkerThighIncrease", "QuadrupedTorsoDensityIncrease", "CartpolePoleLengthIncrease"])
def test_same_seed_same_trajectory(name):
    trajectories = []
    for _ in range(2):
        env = short_env(name, InjectionPoint(episode=1))
        trajectories.append([run_episode(env, seed=7), run_episode(env, seed=8)])  # pre, then post
    for (obs_a, rew_a, _), (obs_b, rew_b, _) in zip(*trajectories):
        np.testing.assert_array_equal(obs_a, obs_b)
        np.testing.assert_array_equal(rew_a, rew_b)
    other = short_env(name, NEVER)
    assert not np.array_equal(other.reset(seed=9)[0], trajectories[0][0][0][0])


@pytest.mark.parametrize("name", ["WalkerThighIncrease", "CartpoleBalancePoleLengthIncrease"])
def test_64_bit_seeds(name):
    """The runner's seeds (otta_lib.seeding) are 64-bit; dm_control's RandomState only takes 32-bit ints."""
    big = 2**63 + 12345
    env = short_env(name, NEVER)
    first = env.reset(seed=big)[0]
    np.testing.assert_array_equal(env.reset(seed=big)[0], first)
    assert not np.array_equal(env.reset(seed=big + 1)[0], first)
    assert not np.array_equal(env.reset(seed=big + 2**32)[0], first)  # the high word matters too
    # Seeds below 2**32 keep the suite's own seeding: the same start as RandomState(seed).
    small = env.reset(seed=5)[0]
    env._random.seed(5)
    np.testing.assert_array_equal(env.reset()[0], small)
    with pytest.raises(ValueError, match=r"seed must be a non-negative int, got 1\.5"):
        mt19937_seed(1.5)


def test_sb3_vector_env_takes_the_runs_seed():
    """The SB3 wrapper seeds sub-env i with env_seed(seed, TRAIN, i), a 64-bit int, as the runner does."""
    from otta_lib.control.registry import make_control_sb3_vec_env

    venv = make_control_sb3_vec_env("CartpoleBalancePoleLengthIncrease", 2, injection=NEVER, time_limit=0.05)
    seeds = venv.seed(3)
    assert max(seeds) >= 2**32
    first = venv.reset()
    venv.seed(3)
    np.testing.assert_array_equal(venv.reset(), first)
    assert not np.array_equal(first[0], first[1])
    venv.close()


def test_info_spaces_and_truncation():
    env = short_env("CartpolePoleLengthIncrease", NEVER)
    obs, info = env.reset(seed=0)
    assert env.observation_space.dtype == np.float32 and obs.dtype == np.float32
    assert obs.shape == env.observation_space.shape == (5,)  # position (3) + velocity (2)
    assert env.action_space.shape == (1,) and env.action_space.low[0] == -1
    assert {"phase", "novelty_phase"} <= set(info) and info["phase"] == "pre"
    steps = 0
    while True:
        _, reward, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        steps += 1
        assert isinstance(reward, float) and info["novelty_phase"] == 0
        if terminated or truncated:
            break
    assert truncated and not terminated and steps == 5  # time limit, discount 1: truncation
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))


def test_render_rgb_array():
    env = short_env("CartpolePoleLengthIncrease", NEVER, render_mode="rgb_array", render_size=(32, 48))
    env.reset(seed=0)
    try:
        frame = env.render()
    except RuntimeError as err:  # no working GL on this machine: the error must say what to do
        assert "MUJOCO_GL" in str(err)
        pytest.skip(f"no GL backend here: {err}")
    assert frame.shape == (32, 48, 3) and frame.dtype == np.uint8
    assert short_env("CartpolePoleLengthIncrease", NEVER).render() is None


# --- bad input -------------------------------------------------------------------------------------------------


def test_unknown_novelty_name():
    with pytest.raises(ValueError, match=r"'WalkerNeckLength'.*allowed:.*WalkerThighIncrease"):
        make_control_env("WalkerNeckLength", NEVER)
    with pytest.raises(ValueError, match="unknown control novelty"):
        gym.make("NovControl/WalkerThighIncrease-v0", novelty="Nope")


@pytest.mark.parametrize(
    "injection, pattern",
    [
        ({"episode": -1}, r"non-negative integer, got -1"),
        ({"step": -5}, r"non-negative integer, got -5"),
        ({"step": 1.5}, r"non-negative integer, got 1\.5"),
        ({"episode": "3"}, r"non-negative integer, got '3'"),
        (5, r"injection must be an InjectionPoint, a dict with 'episode' or 'step', or a sequence of them; got 5"),
        ({"epsiode": 2}, r"'epsiode'.*allowed: 'episode', 'step'"),
        ([InjectionPoint(episode=1), InjectionPoint(episode=2)], r"needs 1 injection point"),
    ],
)
def test_bad_injection_point(injection, pattern):
    with pytest.raises(ValueError, match=pattern):
        make_control_env("CartpolePoleLengthIncrease", injection)


def test_bad_task_values_and_phase():
    with pytest.raises(ValueError, match=r"unknown walker task 'fly'; allowed: \['run', 'stand', 'walk'\]"):
        make_control_env("WalkerThighIncrease", NEVER, task="fly")
    allowed = r"\['balance', 'balance_sparse', 'swingup', 'swingup_sparse'\]"
    with pytest.raises(ValueError, match=rf"unknown cartpole task 'balanse'; allowed: {allowed}"):
        make_control_env("CartpoleBalancePoleLengthIncrease", NEVER, task="balanse")
    with pytest.raises(ValueError, match="positive numbers"):
        make_control_env("WalkerThighIncrease", NEVER, values=(0.2, -0.3))
    env = short_env("WalkerThighIncrease", NEVER)
    with pytest.raises(ValueError, match=r"next_phase must be an int in 0\.\.1, got 2"):
        env.next_phase = 2


# --- the shared vector wrappers drive the phase globally ------------------------------------------------------


def test_gym_vector_injection():
    def make():
        return short_env("CartpolePoleLengthIncrease", InjectionPoint(episode=3))

    venv = GymVecNoveltyInjection(gym.vector.SyncVectorEnv([make, make]))
    _, info = venv.reset(seed=0)
    assert list(info["novelty_phase"]) == [0, 0]  # global episodes 0 and 1
    for _ in range(5):  # both episodes end together at the time limit
        _, _, _, truncated, _ = venv.step(np.zeros((2, 1), np.float32))
    assert truncated.all()
    _, _, _, _, info = venv.step(np.zeros((2, 1), np.float32))  # NEXT_STEP autoreset: episodes 2 and 3
    assert list(info["novelty_phase"]) == [0, 1]
    assert list(venv.env.get_attr("novelty_value")) == [1.0, 2.0]
    pole = [e.physics.named.model.geom_size["pole_1", 1] for e in venv.env.envs]
    assert pole == pytest.approx([0.5, 1.0])
    venv.close()


def test_sb3_vector_injection():
    from stable_baselines3.common.vec_env import DummyVecEnv

    def make():
        return short_env("QuadrupedTorsoDensityIncrease", InjectionPoint(episode=3))

    venv = SB3VecNoveltyInjection(DummyVecEnv([make, make]))
    venv.reset()
    assert venv.get_attr("novelty_value") == [1000.0, 1000.0]
    for _ in range(4):
        _, _, dones, infos = venv.step(np.zeros((2, 12), np.float32))
    assert dones.all()
    assert venv.get_attr("novelty_value") == [1000.0, 2000.0]  # global episodes 2 (pre) and 3 (post)
    masses = [m.named.model.body_mass["torso"] for m in venv.get_attr("physics")]
    assert masses[1] == pytest.approx(2 * masses[0])
    venv.close()


def test_the_injection_keywords_are_novgrids():
    env = make_control_env("CartpolePoleLengthIncrease", injection_episode=3, time_limit=0.1)
    assert env.injection_points == (InjectionPoint(episode=3),)
    env = gym.make("NovControl/CartpolePoleLengthIncrease-v0", injection_step=500, time_limit=0.1)
    assert env.get_wrapper_attr("injection_points") == (InjectionPoint(step=500),)
    with pytest.raises(ValueError, match="give exactly one of injection="):
        make_control_env("CartpolePoleLengthIncrease", injection_episode=1, injection_step=5)
