"""DOPS (thesis ch. 5): exact 80/20 world-model batches, the min-k / max-k split and its overlap, the TD priorities
written back being the ones computed, the Huber critic loss against hand values, and a whole run of ``dops``
through the runner that resumes from a checkpoint bit for bit. Each of the author's code's three omissions (no
write-back, no Huber loss, no 80/20 mix) fails a test here if it comes back."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from otta_lib.agents import get_family
from otta_lib.agents.dreamer import DreamerAgent, DreamerConfig
from otta_lib.agents.dreamer.behaviour import ImaginedBatch
from otta_lib.agents.dreamer.curious_replay import CuriousReplaySelector
from otta_lib.agents.dreamer.dops import DOPSSelector, DOPSSplit, trajectory_td_error
from otta_lib.agents.dreamer.replay import UniformSelector
from otta_lib.experiments.presets import sweep

from test_curious_replay import assert_resumes_identically
from test_dreamer_toys import Chain, FakeRecorder, one_thread, vec  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")


def _spec(**kwargs):
    spec = next(s for s in sweep("worldcloner", "smoke") if s.agent == "dreamerv2" and s.novelty == "LavaProof")
    return replace(spec, agent="dops", agent_kwargs={"preset": "smoke", "train_ratio": 8.0, **kwargs})


def _batch(td):
    """An imagined batch of len(td) trajectories, horizon 1, whose TD errors are ``td``."""
    n = len(td)
    values = torch.zeros(2, n)
    return ImaginedBatch(feats=torch.zeros(2, n, 3), actions=torch.zeros(1, n, 2), rewards=torch.zeros(1, n),
                         continues=torch.ones(2, n), values=values, returns=torch.tensor(td, dtype=torch.float32)[None],
                         advantages=torch.zeros(1, n), weights=torch.ones(1, n), start_index=torch.arange(n))


def test_the_dops_agent_mixes_curious_and_uniform_samples_in_exact_counts_with_a_huber_critic():
    spec = _spec()
    config = spec.agent_config()
    assert config.dreamer.critic_loss == "huber"
    assert config.options["dops_uniform"] == 0.2 and config.options["dops_overlap"] == 0.5
    agent = get_family("dops").build(spec, config)
    try:
        selector = agent.agent.replay.selector
        assert isinstance(selector, DOPSSelector)
        assert isinstance(selector.selectors[0], CuriousReplaySelector)
        assert isinstance(selector.selectors[1], UniformSelector)
        batch = config.dreamer.batch_size
        assert selector.counts == [batch - round(0.2 * batch), round(0.2 * batch)]
        assert isinstance(agent.agent.split, DOPSSplit) and agent.agent.split.overlap == 0.5
    finally:
        agent.close()
    # the ablation keeps DreamerV3's two-hot NLL; a share outside [0, 1] is refused when the agent is built
    assert _spec(critic_loss="nll").agent_config().dreamer.critic_loss == "nll"
    with pytest.raises(ValueError, match=r"dops_uniform = 1.5 is the uniform share"):
        get_family("dops").build(_spec(dops_uniform=1.5), _spec(dops_uniform=1.5).agent_config())


@pytest.mark.parametrize("overlap, n, k", [(0.5, 12, 8), (0.0, 12, 6), (1.0, 12, 12), (0.5, 512, 341)])
def test_the_split_gives_the_actor_the_min_k_and_the_critic_the_max_k(overlap, n, k):
    td = np.random.default_rng(n).permutation(np.linspace(0.1, 3.0, n))
    actor, critic, feedback = DOPSSplit(overlap)(_batch(td))
    assert actor.size == critic.size == k == round(n / (2 - overlap))
    lowest, highest = set(np.argsort(td)[:k]), set(np.argsort(td)[-k:])
    assert set(actor.start_index.tolist()) == lowest and set(critic.start_index.tolist()) == highest
    shared = set(actor.start_index.tolist()) & set(critic.start_index.tolist())
    assert len(shared) == 2 * k - n                                   # W / (2 - W) of the batch
    np.testing.assert_allclose(feedback["td_priority"], np.maximum(td ** 0.7, 1.0), rtol=1e-6)


def test_the_split_orders_by_td_error_where_every_priority_is_one():
    # NovGrid's returns are below 1, so max(|δ|^α, 1) = 1 for every trajectory: the order must still be |δ|'s
    td = np.array([0.5, 0.01, 0.9, 0.2])
    actor, critic, feedback = DOPSSplit(0.0)(_batch(td))
    assert (feedback["td_priority"] == 1.0).all()
    assert actor.start_index.tolist() == [1, 3] and sorted(critic.start_index.tolist()) == [0, 2]


def test_the_td_priorities_written_back_are_the_ones_the_split_computed(monkeypatch):
    spec = _spec()
    built = get_family("dops").build(spec, spec.agent_config())
    agent = built.agent
    computed = []
    split = agent.split

    def recording(batch):
        out = split(batch)
        computed.append((batch.start_index.clone(), trajectory_td_error(batch).clone(), out[2]["td_priority"]))
        return out
    agent.split = recording
    try:
        agent.learn(900, FakeRecorder())
        assert computed
        rows_seen = agent.replay.selector.td_priority
        start_index, td, priority = computed[-1]
        np.testing.assert_allclose(priority, np.maximum(td.numpy() ** 0.7, 1.0), rtol=1e-6)
        assert (rows_seen > 0).any()                        # written back: the author's code left these at 0
        assert set(np.unique(rows_seen[rows_seen > 0])) <= set(np.concatenate([c[2] for c in computed]))
    finally:
        built.close()


def test_dops_refuses_a_batch_without_its_priorities():
    selector = DOPSSelector([UniformSelector(4)], [2], size=10)
    with pytest.raises(ValueError, match="needs its split's 'td_priority'"):
        selector.update(np.arange(2), {"rows": np.zeros((2, 4), int), "wm_loss": np.zeros((2, 4))})


def test_the_huber_critic_loss_is_eq_5_2_against_hand_values():
    config = DreamerConfig.v3("smoke", prefill=64, train_ratio=8.0, critic_loss="huber", slow_critic_reg=0.0)
    agent = DreamerAgent(vec(Chain), config, 0)
    agent.learn(80, FakeRecorder())
    _, batch = agent.replay.sample(config.batch_size, agent.rng)
    imagined = agent._imagine(*agent.world_model_step(batch)[:3])
    mean = agent.critic.mean_of(imagined.critic_out).detach()
    delta = (mean - imagined.returns.detach()).numpy()
    # 0.5 δ² where |δ| <= 1, |δ| - 0.5 beyond
    hand = np.where(np.abs(delta) <= 1, 0.5 * delta ** 2, np.abs(delta) - 0.5)
    expected = (imagined.weights.numpy() * hand).mean()
    assert float(agent._critic_loss(imagined).detach()) == pytest.approx(expected, rel=1e-5)
    for d, h in ((0.5, 0.125), (-2.0, 1.5), (1.0, 0.5)):          # the formula at its kink and either side
        assert float(torch.nn.functional.huber_loss(torch.tensor(d), torch.tensor(0.0), delta=1.0)) == h


def test_dops_runs_through_the_runner_and_resumes_identically(tmp_path):
    assert_resumes_identically(_spec(), tmp_path)


def test_the_dops_study_runs_the_three_replay_schemes_on_identical_tasks_at_every_scale():
    from otta_lib.experiments.presets import DOPS_AGENTS

    for scale in ("smoke", "small", "paper"):
        specs = sweep("dops", scale)
        by_task = {}
        for spec in specs:
            by_task.setdefault((spec.novelty, spec.seed), []).append(spec)
        for (novelty, seed), group in by_task.items():
            assert tuple(s.agent for s in group) == DOPS_AGENTS, (scale, novelty, seed)
            others = [{k: v for k, v in s.as_dict().items() if k != "agent"} for s in group]
            assert all(o == others[0] for o in others)                          # nothing but the agent differs
            assert group[0].agent_kwargs["preset"] == scale                       # the scale's Dreamer preset
        assert len({seed for _, seed in by_task}) >= (1 if scale == "smoke" else 5)
    assert {s.agent_kwargs["train_ratio"] for s in sweep("dops", "smoke")} == {8.0}   # CI's plumbing, cheaper
    assert all(set(s.agent_kwargs) == {"preset"} for scale in ("small", "paper") for s in sweep("dops", scale))
    # both directions of a physics novelty at smoke, the thesis's four RWRL and two NovGrid novelties at paper
    assert {"CartpoleBalancePoleLengthIncrease", "CartpoleBalancePoleLengthDecrease", "DoorKeyChange"} == {
        s.novelty for s in sweep("dops", "smoke")}
    assert {s.novelty for s in sweep("dops", "paper")} == {
        "WalkerThighIncrease", "WalkerThighDecrease", "QuadrupedTorsoDensityIncrease",
        "QuadrupedTorsoDensityDecrease", "DoorKeyChange", "CrossingBarrier"}


def test_dops_runs_a_dm_control_novelty_through_the_runner_and_resumes_identically(tmp_path):
    """Continuous actions, 1,000-step episodes, the pole lengthened at the injection: the selector's sum trees,
    visit counts and the split's priorities survive a checkpoint there too."""
    spec = next(s for s in sweep("dops", "smoke") if s.agent == "dops" and s.novelty.startswith("CartpoleBalance"))
    assert_resumes_identically(spec, tmp_path)
