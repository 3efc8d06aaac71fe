"""The intrinsic reward's strength: every method's reward divided by its running standard deviation before β
(``normalise="running"``), the β presets (one calibrated β for all methods, or the thesis's per-method β on raw
rewards), and the effective strength an untrained policy meets."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from otta_lib.agents.exploration import METHODS, get_method, make_agent
from otta_lib.agents.exploration.agent import ExplorationPPO, RunningScale, measure_strength
from otta_lib.agents.exploration.intrinsic import CALIBRATED_BETA, IntrinsicConfig, IntrinsicReward
from otta_lib.agents.ppo import PPOConfig, flat_image_wrappers
from otta_lib.experiments.spec import RunSpec
from otta_lib.novgrid import make_novgrid_sb3_vec_env

INTRINSIC = [name for name, m in METHODS.items() if m.module is not None]
SMOKE_PPO = PPOConfig(n_steps=32, batch_size=32, n_epochs=2)
# The appendix's hyper-parameter table ("Final Value" of beta); DIAYN is not in it (ours).
APPENDIX_BETA = {"re3": 0.01, "ride": 0.001, "rise": 0.002, "rnd": 0.002, "ngu": 0.0005, "icm": 0.0003,
                 "girl": 0.0005, "revd": 0.00005, "diayn": 0.001}


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _venv(n_envs=2):
    return make_novgrid_sb3_vec_env("DoorKeyChange", n_envs, size=6, injection_step=10**6, max_steps=20,
                                    wrappers=flat_image_wrappers())


def _params(model) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in model.policy.parameters()])


# -- the running scale ---------------------------------------------------------------------------------------

def test_running_scale_hand_case():
    scale = RunningScale()
    assert scale.std == 0.0 and scale.scale == 1e-8  # nothing seen yet: only the floor
    scale.update(np.array([1.0, 2.0, 3.0]))
    assert scale.std == pytest.approx(np.sqrt(2 / 3), rel=1e-15)  # population std of 1, 2, 3
    np.testing.assert_allclose(scale.normalise(np.array([3.0])), [3.0 / np.sqrt(2 / 3)], rtol=1e-7)
    scale.update(np.array([[4.0], [5.0]]))
    assert (scale.count, scale.mean, scale.std) == (5, pytest.approx(3.0), pytest.approx(np.sqrt(2.0), rel=1e-15))


def test_running_scale_is_the_std_of_everything_so_far():
    rng = np.random.default_rng(0)
    batches = [rng.exponential(s, size=n) for s, n in ((0.01, 7), (5.0, 300), (0.2, 1), (40.0, 64))]
    scale = RunningScale()
    for i, batch in enumerate(batches):
        scale.update(batch)
        assert scale.std == pytest.approx(np.concatenate(batches[:i + 1]).std(), rel=1e-12)


def test_running_scale_floor_and_bad_values():
    scale = RunningScale()
    scale.update(np.zeros(10))  # REVD's first episode: all rewards 0
    np.testing.assert_array_equal(scale.normalise(np.zeros(3)), 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        scale.update(np.array([1.0, np.nan]))
    with pytest.raises(ValueError, match="floor must be > 0"):
        RunningScale(floor=0.0)


# -- normalisation inside the agent ---------------------------------------------------------------------------

class Scripted(IntrinsicReward):
    """Returns a fixed reward sequence, one (T, N) array per rollout: a known input to the agent's normaliser."""

    def __init__(self, observation_space, action_space, rewards):
        super().__init__(observation_space, action_space, IntrinsicConfig(), seed=0)
        self.rewards = list(rewards)

    def compute(self, rollout):
        return self.rewards.pop(0).astype(np.float32)


def _scripted_agent(rewards, beta, normalise="running"):
    venv = _venv()
    module = Scripted(venv.observation_space, venv.action_space, rewards)
    return ExplorationPPO("MlpPolicy", venv, intrinsic=module, beta=beta, normalise=normalise, seed=5, verbose=0,
                          device="cpu", **SMOKE_PPO.as_dict())


def _collect(model, rollouts):
    """The buffer's rewards after each of ``rollouts`` rollouts of the unchanged policy (no update between)."""
    _, callback = model._setup_learn(10**6, None)
    callback.on_training_start({}, {})
    out = []
    for _ in range(rollouts):
        model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
        out.append(model.rollout_buffer.rewards.copy())
    return out


def test_a_known_reward_sequence_is_divided_by_the_running_std_of_all_rewards_so_far():
    rng = np.random.default_rng(1)
    first, second = rng.exponential(0.05, (32, 2)), rng.exponential(3.0, (32, 2))
    with_reward = _collect(_scripted_agent([first, second], beta=0.5), 2)
    task_only = _collect(_scripted_agent([first, second], beta=0.0), 2)
    # rollout 1 is divided by its own std; rollout 2 by the std of both rollouts' 128 rewards
    expected = [0.5 * first / first.std(), 0.5 * second / np.concatenate([first, second]).std()]
    for got, task, want in zip(with_reward, task_only, expected):
        np.testing.assert_allclose(got - task, want, rtol=1e-5, atol=1e-6)


def test_normalise_none_adds_the_raw_reward():
    rewards = [np.full((32, 2), 7.0), np.linspace(0, 1, 64).reshape(32, 2)]
    with_reward = _collect(_scripted_agent([r.copy() for r in rewards], beta=0.5, normalise="none"), 2)
    task_only = _collect(_scripted_agent([r.copy() for r in rewards], beta=0.0, normalise="none"), 2)
    for got, task, raw in zip(with_reward, task_only, rewards):
        np.testing.assert_allclose(got - task, 0.5 * raw, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("normalise", ["running", "none"])
@pytest.mark.parametrize("method", ["rnd", "re3", "revd"])
def test_beta_zero_is_bit_identical_to_plain_ppo_under_either_normalisation(method, normalise):
    trained = []
    for agent, settings in ((method, {"beta": 0.0, "normalise": normalise}), ("ppo", {})):
        model = make_agent(agent, _venv(), SMOKE_PPO, 5, **settings)
        model.learn(128)
        trained.append(_params(model))
    assert torch.equal(*trained)


def test_normalised_rewards_reach_the_update_and_are_logged():
    model = make_agent("rnd", _venv(), SMOKE_PPO, 5, beta=1.0)
    _collect(model, 2)  # no dump_logs in between: the logger still holds the last rollout's values
    record = model.last_intrinsic
    np.testing.assert_allclose(record.normalised, record.raw / record.scale, rtol=1e-6)
    assert record.scale == pytest.approx(model.reward_scale.std)
    logged = model.logger.name_to_value
    assert logged["exploration/strength_per_step"] == pytest.approx(float(record.normalised.mean()), rel=1e-6)
    assert logged["exploration/intrinsic_scale"] == record.scale


def test_bad_normalise_is_a_clear_error():
    with pytest.raises(ValueError, match=r"unknown normalise 'std'; allowed: \['running', 'none'\]"):
        ExplorationPPO("MlpPolicy", _venv(), normalise="std")


# -- β presets -------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", INTRINSIC)
def test_presets_select_the_documented_beta(method):
    m = get_method(method)
    calibrated, thesis = m.make_config(), m.make_config(beta_preset="thesis")
    assert (calibrated.resolved_beta, calibrated.resolved_normalise) == (CALIBRATED_BETA, "running")
    assert (thesis.resolved_beta, thesis.resolved_normalise) == (APPENDIX_BETA[method], "none")
    assert m.config_class.THESIS_BETA == APPENDIX_BETA[method]
    for preset in ("calibrated", "thesis"):  # an explicit beta or normalise overrides the preset's
        explicit = m.make_config(beta_preset=preset, beta=0.25, normalise="running")
        assert (explicit.resolved_beta, explicit.resolved_normalise) == (0.25, "running")


def test_the_calibrated_beta_is_one_for_all_methods_and_the_agent_uses_the_preset():
    assert len({get_method(m).make_config().resolved_beta for m in INTRINSIC}) == 1
    calibrated = make_agent("ngu", _venv(), SMOKE_PPO, 5)
    thesis = make_agent("ngu", _venv(), SMOKE_PPO, 5, beta_preset="thesis")
    assert (calibrated.beta, calibrated.normalise) == (CALIBRATED_BETA, "running")
    assert (thesis.beta, thesis.normalise) == (0.0005, "none")


def test_unknown_preset_and_normalisation_are_clear_errors():
    with pytest.raises(ValueError, match=r"unknown RNDConfig.beta_preset 'tuned'; allowed: \['calibrated', 'thesis'\]"):
        get_method("rnd").make_config(beta_preset="tuned")
    with pytest.raises(ValueError, match=r"unknown RE3Config.normalise 'rms'; allowed: \['running', 'none'\]"):
        get_method("re3").make_config(normalise="rms")
    with pytest.raises(ValueError, match=r"unknown ICMConfig.beta_preset 'paper'"):
        RunSpec("exploration", "DoorKeyChange", 6, 10, 10, agent="icm", agent_kwargs={"beta_preset": "paper"})
    with pytest.raises(ValueError, match=r"unknown noisynets hyper-parameters \['beta_preset'\]"):
        RunSpec("exploration", "DoorKeyChange", 6, 10, 10, agent="noisynets",
                agent_kwargs={"beta_preset": "thesis"})


def test_runspec_accepts_the_strength_settings():
    spec = RunSpec("exploration", "DoorKeyChange", 6, 10, 10, agent="revd",
                   agent_kwargs={"beta_preset": "thesis", "normalise": "running", "n_steps": 64})
    assert spec.agent_config().settings == {"beta_preset": "thesis", "normalise": "running"}


# -- effective strength ----------------------------------------------------------------------------------------

def test_measure_strength_is_beta_times_the_normalised_reward():
    results = [measure_strength(make_agent("re3", _venv(), SMOKE_PPO, 5, beta=beta), rollouts=3)
               for beta in (0.01, 0.02)]
    low, high = results
    assert low["steps"] == 3 * 32 * 2 and low["episodes"] >= 4 and low["episode_length"] <= 20
    assert low["strength_per_step"] == pytest.approx(0.01 * low["normalised_per_step"])
    # the same untrained policy and rewards: twice the β is twice the strength
    assert high["strength_per_step"] == pytest.approx(2 * low["strength_per_step"])
    assert high["strength_per_episode"] == pytest.approx(2 * low["strength_per_episode"])
    # every episode is 20 steps, so the per-episode strength is about 20 times the per-step one
    assert 5 * low["strength_per_step"] < low["strength_per_episode"] < 40 * low["strength_per_step"]


def test_measure_strength_needs_an_intrinsic_reward():
    with pytest.raises(ValueError, match="needs an agent with an intrinsic reward"):
        measure_strength(make_agent("ppo", _venv(), SMOKE_PPO, 5))
    with pytest.raises(ValueError, match="rollouts must be an int >= 1"):
        measure_strength(make_agent("rnd", _venv(), SMOKE_PPO, 5), rollouts=0)
