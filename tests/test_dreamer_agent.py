"""Dreamer end to end: the bottleneck seam, learning on toys, determinism, checkpoint kill/resume, and smoke runs
on NovGrid (vector and pixel observations) and dm_control."""

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from otta_lib.agents.dreamer import DreamerAgent, DreamerConfig, IdentityBottleneck

from test_dreamer_toys import Chain, Corridor, FakeRecorder, one_thread, vec  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")


def _params(agent):
    return torch.cat([p.detach().flatten() for m in (agent.wm, agent.actor, agent.critic)
                      for p in m.parameters()])


class ProbeBottleneck(IdentityBottleneck):
    """Identity on the latent, plus an aux loss on a parameter nothing else uses."""

    def __init__(self, feat_dim):
        super().__init__(feat_dim)
        self.probe = nn.Parameter(torch.ones(3))

    def forward(self, feat, context):
        return feat, {"probe": 10.0 * (self.probe ** 2).sum()}


def test_bottleneck_aux_losses_reach_the_world_model_loss():
    config = DreamerConfig.v3("smoke", prefill=64, train_ratio=16.0)
    agent = DreamerAgent(vec(Chain), config, 0, bottleneck=ProbeBottleneck)
    assert agent.wm.bottleneck.probe in set(agent.wm.parameters())
    actor, critic = ([p.detach().clone() for p in m.parameters()] for m in (agent.actor, agent.critic))
    agent.learn(100, FakeRecorder())
    # Every part learns in the default (REINFORCE) path: the actor and the critic move too.
    for before, module in ((actor, agent.actor), (critic, agent.critic)):
        assert all(not torch.equal(a, p) for a, p in zip(before, module.parameters())), module
    assert agent.updates()["world_model_updates"] > 0
    probe = agent.wm.bottleneck.probe.detach()
    assert (probe < 1.0).all()                      # only the aux loss can move it: it reached the optimiser
    assert agent.last_metrics["wm_loss"] > 10.0 * float((probe ** 2).sum()) * 0.99


class LossLog(FakeRecorder):
    def __init__(self, agent):
        super().__init__()
        self.agent, self.losses = agent, []

    def step(self, **kw):
        super().step(**kw)
        if self.agent.last_metrics:
            self.losses.append(self.agent.last_metrics["wm_loss"])


def test_world_model_loss_falls_on_a_deterministic_env():
    config = DreamerConfig.v3("smoke", prefill=100, train_ratio=32.0, free_bits=0.0)
    agent = DreamerAgent(vec(Chain), config, 1)
    log = LossLog(agent)
    agent.learn(700, log)
    first, last = np.mean(log.losses[:10]), np.mean(log.losses[-10:])
    assert last < 0.5 * first, (first, last)


def test_agent_solves_a_short_corridor():
    config = DreamerConfig.v3("smoke", prefill=200, train_ratio=32.0)
    recorder = FakeRecorder()
    agent = DreamerAgent(vec(lambda: Corridor(7, 12)), config, 0)
    agent.learn(1800, recorder)
    last = recorder.episodes[-20:]
    assert np.mean([r for _, _, r, _, _ in last]) >= 0.9
    assert np.mean([n for _, _, _, n, _ in last]) <= 8.5          # shortest path 6 steps; random ~11.5
    # act() plays the learned policy on a fresh env, without touching the training state.
    h_before = agent._h.clone()
    env, total = Corridor(7, 12), 0.0
    obs, _ = env.reset()
    state, done = None, False
    while not done:
        action, state = agent.act(obs, state, deterministic=True)
        assert isinstance(action, int)
        obs, r, term, trunc, _ = env.step(action)
        total, done = total + r, term or trunc
    assert total == 1.0 and torch.equal(agent._h, h_before)


def _run(seed, steps=400, version="v3"):
    config = (DreamerConfig.v3 if version == "v3" else DreamerConfig.v2)("smoke", prefill=100, train_ratio=16.0)
    recorder = FakeRecorder()
    agent = DreamerAgent(vec(lambda: Corridor(7, 12)), config, seed)
    agent.learn(steps, recorder)
    return recorder.episodes, _params(agent)


def test_same_seed_same_curve():
    eps_a, params_a = _run(3)
    eps_b, params_b = _run(3)
    eps_c, params_c = _run(4)
    assert eps_a == eps_b and torch.equal(params_a, params_b)
    assert eps_a != eps_c and not torch.equal(params_a, params_c)


@pytest.mark.parametrize("version", ["v3", "v2"])
def test_checkpoint_kill_and_resume_is_identical(tmp_path, version):
    config = (DreamerConfig.v3 if version == "v3" else DreamerConfig.v2)("smoke", prefill=100, train_ratio=16.0)
    make = lambda: vec(lambda: Corridor(7, 12))  # noqa: E731
    straight = FakeRecorder()
    agent = DreamerAgent(make(), config, 5)
    agent.learn(500, straight, checkpoint_path=tmp_path / "straight.ckpt", checkpoint_every=100)

    path = tmp_path / "run.ckpt"
    killed = FakeRecorder(raise_at=330)
    with pytest.raises(KeyboardInterrupt):
        DreamerAgent(make(), config, 5).learn(500, killed, checkpoint_path=path, checkpoint_every=100)
    assert path.exists() and not list(tmp_path.glob("run.ckpt.tmp*"))
    fresh, resumed = FakeRecorder(), DreamerAgent(make(), config, 5)
    resumed.learn(500, fresh, checkpoint_path=path, checkpoint_every=100)
    assert fresh.episodes == straight.episodes and len(fresh.episodes) > 10
    assert torch.equal(_params(resumed), _params(agent))
    assert resumed.updates() == agent.updates()
    assert fresh.calls == straight.calls


def test_v2_configuration_learns_the_corridor_world_model():
    config = DreamerConfig.v2("smoke", prefill=100, train_ratio=32.0)
    agent = DreamerAgent(vec(Chain), config, 0)
    log = LossLog(agent)
    agent.learn(500, log)
    assert agent.critic.twohot is None and not agent.config.symlog_inputs
    assert np.mean(log.losses[-10:]) < 0.5 * np.mean(log.losses[:10])


def test_continuous_actions_train_by_dynamics_backprop():
    # No entropy bonus: the actor can only move through the gradient of the returns via the learned dynamics.
    config = DreamerConfig.v3("smoke", prefill=64, train_ratio=16.0, entropy_continuous=0.0)
    agent = DreamerAgent(vec(lambda: Chain(continuous=True)), config, 0)
    before = [p.detach().clone() for p in agent.actor.parameters()]
    agent.learn(200, FakeRecorder())
    assert agent.updates()["policy_updates"] > 0
    assert any(not torch.equal(a, p) for a, p in zip(before, agent.actor.parameters()))
    action, _ = agent.act(np.eye(4, dtype=np.float32)[0], None, deterministic=False)
    assert action.dtype == np.float32 and action.shape == (2,) and np.abs(action).max() <= 1.0


def _smoke(venv, steps=300):
    config = DreamerConfig.v3("smoke", prefill=100, train_ratio=8.0)
    recorder = FakeRecorder()
    agent = DreamerAgent(venv, config, 0)
    agent.learn(steps, recorder)
    assert agent.env_steps >= steps and agent.updates()["world_model_updates"] > 0
    # (the reward bias is NaN by definition on a batch without a zero-reward step, as dm_control's often are)
    assert np.isfinite([v for k, v in agent.last_metrics.items() if k != "reward_bias_at_zero"]).all()
    return agent, recorder


def test_smoke_novgrid_vector():
    from otta_lib.agents.ppo import flat_image_wrappers
    from otta_lib.novgrid import make_novgrid_sb3_vec_env

    venv = make_novgrid_sb3_vec_env("DoorKeyChange", 2, size=6, injection_step=150,
                                    wrappers=flat_image_wrappers(), max_steps=40)
    agent, recorder = _smoke(venv)
    assert agent.kind == "vector" and agent.replay.obs.dtype == np.uint8
    assert {phase for *_, phase in recorder.episodes} == {0, 1}
    action, state = agent.act(venv.observation_space.sample(), None, True)
    assert isinstance(action, int) and 0 <= action < 7


def test_smoke_novgrid_pixels():
    from minigrid.wrappers import ImgObsWrapper, RGBImgPartialObsWrapper

    from otta_lib.novgrid import make_novgrid_sb3_vec_env

    venv = make_novgrid_sb3_vec_env("DoorKeyChange", 2, size=6, injection_step=1000,
                                    wrappers=(RGBImgPartialObsWrapper, ImgObsWrapper), max_steps=40)
    assert venv.observation_space.shape == (56, 56, 3)
    agent, _ = _smoke(venv, steps=200)
    assert agent.kind == "pixels" and agent.replay.obs.dtype == np.uint8


def test_smoke_dm_control_state():
    from otta_lib.control.registry import make_control_sb3_vec_env

    venv = make_control_sb3_vec_env("CartpolePoleLengthIncrease", 2, injection_step=150, time_limit=1.0)
    agent, recorder = _smoke(venv, steps=300)
    assert not agent.discrete and agent.kind == "vector" and len(recorder.episodes) >= 2


class CriticOnlySplit:
    """The actor gets its half of the trajectories with zero weight; the critic gets the other half."""

    def __init__(self):
        self.seen = []

    def __call__(self, batch):
        self.seen.append((batch.size, batch.feats.shape, batch.returns.shape, batch.weights.shape))
        half = batch.size // 2
        actor = batch.take(torch.arange(half))
        actor.weights = torch.zeros_like(actor.weights)
        return actor, batch.take(torch.arange(half, batch.size))


def test_behaviour_split_decides_what_actor_and_critic_learn_from():
    config = DreamerConfig.v3("smoke", prefill=64, train_ratio=16.0)
    split = CriticOnlySplit()
    agent = DreamerAgent(vec(Chain), config, 0, behaviour_split=split)
    actor_before = [p.detach().clone() for p in agent.actor.parameters()]
    critic_before = [p.detach().clone() for p in agent.critic.parameters()]
    agent.learn(150, FakeRecorder())
    n, h = config.batch_size * config.seq_len, config.horizon
    assert split.seen and all(s == (n, (h + 1, n, agent.wm.bottleneck.out_dim), (h, n), (h, n)) for s in split.seen)
    # Zero weights give the actor a zero gradient, so Adam leaves it where it was; the critic moved.
    assert all(torch.equal(a, p) for a, p in zip(actor_before, agent.actor.parameters()))
    assert any(not torch.equal(a, p) for a, p in zip(critic_before, agent.critic.parameters()))


def test_diagnostics_average_each_window_of_updates_and_the_reward_bias_reads_the_zero_reward_steps():
    # Chain's reward is 0 in one state of four. The reward head's prediction is replaced by 0.25 + 10 * reward, so
    # its mean is exactly 0.25 on the steps whose reward is 0 and above it on any mix that includes a rewarded step.
    config = DreamerConfig.v2("smoke", prefill=64, train_ratio=16.0)
    agent = DreamerAgent(vec(Chain), config, 0, diagnostics_every=3)
    nll_and_mean = agent.wm.reward.nll_and_mean
    rewarded = []

    def known_prediction(latent, target):
        rewarded.append(bool((target != 0).any()))
        return nll_and_mean(latent, target)[0], 0.25 + 10.0 * target

    agent.wm.reward.nll_and_mean = known_prediction
    agent.learn(300, FakeRecorder())
    assert all(rewarded)
    rows = agent.diagnostics
    assert len(rows) == agent.wm_updates // 3 > 2
    assert [r["world_model_updates"] for r in rows] == [3 * (i + 1) for i in range(len(rows))]
    assert all(r["reward_bias_at_zero"] == pytest.approx(0.25, abs=1e-6) for r in rows)
    assert all(0.0 < r["policy_entropy"] <= np.log(3) + 1e-6 and np.isfinite(r["critic_value"]) for r in rows)
    assert np.all(np.diff([r["env_step"] for r in rows]) >= 0)


def test_the_critics_largest_value_is_the_windows_maximum_not_its_mean():
    agent = DreamerAgent(vec(Chain), DreamerConfig.v2("smoke", prefill=64, train_ratio=16.0), 0, diagnostics_every=3)
    per_update = []
    record = agent._record_diagnostics

    def spy():
        per_update.append((agent.last_metrics["critic_value"], agent.last_metrics["critic_value_max"]))
        record()

    agent._record_diagnostics = spy
    agent.learn(300, FakeRecorder())
    rows = agent.diagnostics
    assert len(rows) > 2
    for i, row in enumerate(rows):
        window = per_update[3 * i:3 * i + 3]
        assert row["critic_value_max"] == pytest.approx(max(m for _, m in window), rel=1e-12)
        assert row["critic_value"] == pytest.approx(np.mean([v for v, _ in window]), rel=1e-12)
    # The maximum is over every imagined state, so it is never below the mean over the start states.
    assert all(m >= v for v, m in per_update)
    assert len({m for _, m in per_update}) > 1


def test_diagnostics_every_must_be_a_positive_int():
    with pytest.raises(ValueError, match="diagnostics_every must be a positive int"):
        DreamerAgent(vec(Chain), DreamerConfig.v3("smoke"), 0, diagnostics_every=0)


def _cartpole_venv():
    from otta_lib.control.registry import make_control_sb3_vec_env

    return make_control_sb3_vec_env("CartpolePoleLengthIncrease", 2, injection_step=10**9, time_limit=1.0)


@pytest.mark.parametrize("make_venv", [lambda: vec(Chain), _cartpole_venv], ids=["discrete", "continuous"])
def test_the_actor_loss_from_imagination_equals_a_fresh_actor_pass(make_venv):
    # Imagination caches the actor's entropy (and, for REINFORCE, log-probabilities) from the pass that chose the
    # actions; the loss and its gradient must be those of a separate pass over the imagined states.
    agent = DreamerAgent(make_venv(), DreamerConfig.v3("smoke", prefill=64, train_ratio=8.0), 0)
    agent.learn(80, FakeRecorder())
    _, batch = agent.replay.sample(agent.config.batch_size, agent.rng)
    imagined = agent._imagine(*agent.world_model_step(batch)[:3])
    assert imagined.policy_entropy is not None
    assert (imagined.policy_logp is not None) == agent.discrete

    def loss_and_grads(b):
        agent.actor.zero_grad(set_to_none=True)
        loss, entropy = agent._actor_loss(b)
        loss.backward(retain_graph=True)
        return loss.detach(), entropy, [p.grad.clone() for p in agent.actor.parameters()]

    cached = loss_and_grads(imagined)
    fresh = loss_and_grads(dataclasses.replace(imagined, policy_logp=None, policy_entropy=None))
    torch.testing.assert_close(cached[0], fresh[0], rtol=1e-5, atol=1e-6)
    assert cached[1] == pytest.approx(fresh[1], rel=1e-5)
    for a, b in zip(cached[2], fresh[2]):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


# ------------------------------------------------------------------------- issue 33's defects, each pinned
def test_discrete_dynamics_backprop_gives_the_actor_a_gradient():
    # A one-hot sample drawn without straight-through carries no gradient to the actor: the actor then never
    # learns, and nothing said so (measured gradient norm 0.0 before the fix).
    config = DreamerConfig.v3("smoke", prefill=64, train_ratio=8.0, actor_grad_discrete="dynamics")
    agent = DreamerAgent(vec(Chain), config, 0)
    agent.learn(80, FakeRecorder())
    _, batch = agent.replay.sample(config.batch_size, agent.rng)
    imagined = agent._imagine(*agent.world_model_step(batch)[:3])
    agent.actor.zero_grad(set_to_none=True)
    loss, _ = agent._actor_loss(imagined)
    loss.backward()
    # the entropy alone has a gradient too: measure the return's part by switching the entropy off
    agent.actor.zero_grad(set_to_none=True)
    imagined = agent._imagine(*agent.world_model_step(batch)[:3])
    (-(imagined.weights * imagined.returns / agent._scale).mean()).backward()
    norm = torch.sqrt(sum((p.grad ** 2).sum() for p in agent.actor.parameters() if p.grad is not None))
    assert float(norm) > 0.0


@pytest.mark.parametrize("version, expected", [("v3", "mode"), ("v2", "mean")])
def test_imagination_discounts_by_the_continue_heads_mode_in_v3_and_its_probability_in_v2(version, expected):
    config = getattr(DreamerConfig, version)("smoke", prefill=64, train_ratio=8.0)
    assert config.imagine_continue == expected
    agent = DreamerAgent(vec(Chain), config, 0)
    agent.learn(80, FakeRecorder())
    _, batch = agent.replay.sample(config.batch_size, agent.rng)
    h, z, cont = agent.world_model_step(batch)[:3]
    imagined = agent._imagine(h, z, cont)
    imagined_cont = imagined.continues[1:]
    binary = bool(((imagined_cont == 0) | (imagined_cont == 1)).all())
    assert binary == (expected == "mode")
    if expected == "mode":   # 1 where the head's probability is above a half, as the reference code's mode
        logits = agent.wm.cont(imagined.feats[1:]).squeeze(-1)
        torch.testing.assert_close(imagined_cont, (logits > 0).float())


def test_v3_learns_its_initial_state_and_v2_starts_from_zeros():
    v3 = DreamerAgent(vec(Chain), DreamerConfig.v3("smoke", prefill=64, train_ratio=8.0), 0)
    rssm = v3.wm.rssm
    assert any(p is rssm.initial_weight for p in v3.wm.parameters())   # trained by the world model's optimiser
    before = rssm.initial_weight.detach().clone()
    v3.learn(120, FakeRecorder())
    assert not torch.equal(before, rssm.initial_weight.detach())
    h0, z0 = rssm.initial(3)
    torch.testing.assert_close(h0, torch.tanh(rssm.initial_weight).expand(3, -1))
    assert torch.equal(z0.reshape(3, rssm.stoch, rssm.classes).sum(-1), torch.ones(3, rssm.stoch))   # one-hot
    # an episode's first step starts from it, whatever state came before
    embed = torch.zeros(3, v3.wm.encoder.out_dim)
    with torch.no_grad():
        stale = (torch.randn(3, rssm.deter), torch.zeros(3, rssm.stoch * rssm.classes))
        action = torch.zeros(3, v3.action_dim)
        h_reset = rssm.obs_step(*stale, action, embed, torch.ones(3), torch.Generator().manual_seed(0))[0]
        h_fresh = rssm.obs_step(h0, z0, action, embed, torch.zeros(3), torch.Generator().manual_seed(0))[0]
    torch.testing.assert_close(h_reset, h_fresh)
    v2 = DreamerAgent(vec(Chain), DreamerConfig.v2("smoke", prefill=64, train_ratio=8.0), 0)
    assert not hasattr(v2.wm.rssm, "initial_weight")
    assert all(bool((t == 0).all()) for t in v2.wm.rssm.initial(2))


@pytest.mark.parametrize("field, value", [("initial_state", "random"), ("imagine_continue", "sample")])
def test_unknown_initial_state_or_continue_is_refused_by_name(field, value):
    with pytest.raises(ValueError, match=f"{field} = '{value}' is not allowed"):
        DreamerConfig.v3("smoke", **{field: value})


def _corridor_curve(config, steps=5000, seed=0):
    recorder = FakeRecorder()
    DreamerAgent(vec(lambda: Corridor(9, 20)), config, seed).learn(steps, recorder)
    last = recorder.episodes[-20:]
    return np.mean([r for _, _, r, _, _ in last]), np.mean([n for _, _, _, n, _ in last])


def test_small_preset_learns_a_corridor_in_5k_steps_where_the_papers_rates_at_ratio_8_do_not(one_thread):
    """Issue 33's preset over a whole run (its learning curve, not a component): ``v3("small")`` -- learning
    rates x10 and train ratio 32 -- walks a 9-cell corridor (shortest path 8 steps; a random walk reaches the end
    within 20 steps in ~20% of episodes) on every one of its last 20 episodes after 5k env steps (~50 CPU-s;
    seeds 0 and 1 both by ~4.2k). The paper's rates at ratio 8, the preset before the pilot, do not (0.25)."""
    from otta_lib.agents.dreamer.config import V3_SMALL

    success, length = _corridor_curve(DreamerConfig.v3("small"))
    assert success >= 0.95 and length <= 10.0, (success, length)
    paper = DreamerConfig.v3("small", wm_lr=1e-4, actor_lr=3e-5, critic_lr=3e-5, train_ratio=8.0)
    assert paper != DreamerConfig.v3("small") and set(V3_SMALL) == {"wm_lr", "actor_lr", "critic_lr", "train_ratio"}
    success, _ = _corridor_curve(paper)
    assert success < 0.6, success
