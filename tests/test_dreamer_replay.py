"""Replay: sequences never cross the write head, episode starts reset the RSSM, the selector contract; config
validation errors."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from otta_lib.agents.dreamer import DreamerAgent, DreamerConfig, SequenceReplay, UniformSelector
from otta_lib.agents.dreamer.replay import FEEDBACK
from otta_lib.agents.dreamer.config import check_spaces
from otta_lib.agents.dreamer.rssm import RSSM

from test_dreamer_toys import Chain, Corridor, FakeRecorder, one_thread, vec  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")


def _filled(capacity=40, envs=2, seq=5, writes=57, episode=7):
    replay = SequenceReplay(capacity, envs, (1,), np.float32, 1, seq)
    for t in range(writes):
        first = np.full(envs, t % episode == 0)
        replay.add(np.arange(envs), np.array([[t], [1000 + t]], np.float32)[:envs], np.zeros((envs, 1)),
                   np.zeros(envs), first, np.zeros(envs, bool))
    return replay


def test_sequences_never_cross_the_write_head():
    replay = _filled()
    rng = np.random.default_rng(0)
    valid = replay.valid_starts()
    assert valid.total == 2 * (20 - 5 + 1)
    seen = set()
    for _ in range(200):
        starts, batch = replay.sample(16, rng)
        t = batch["obs"][..., 0]
        # Each sequence is consecutive in time (so it never jumps over the write head) and holds only data of
        # the last 20 writes of its stream.
        assert (np.diff(t, axis=1) == 1).all()
        base = np.where(t[:, :1] >= 1000, 1000, 0)
        assert ((t - base) >= 57 - 20).all() and ((t - base) <= 56).all()
        seen |= set(starts.tolist())
    assert seen == set(valid.all().tolist())        # uniform reaches every valid start, and only those


def test_partly_filled_ring_and_too_small_capacity():
    replay = _filled(writes=6)
    assert replay.valid_starts().total == 2 * 2
    assert not _filled(writes=4).can_sample()
    with pytest.raises(ValueError, match="less than one sequence"):
        SequenceReplay(9, 2, (1,), np.float32, 1, 5)


def test_sequences_carry_is_first_at_episode_starts():
    replay = _filled(writes=30)
    _, batch = replay.sample(64, np.random.default_rng(1))
    t = batch["obs"][..., 0] % 1000
    assert np.array_equal(batch["is_first"], t % 7 == 0)
    assert batch["is_first"][:, 1:].any()             # some sequences do span an episode start


def test_is_first_resets_the_rssm_inside_a_sequence():
    torch.manual_seed(0)
    config = DreamerConfig.v3("smoke")
    rssm = RSSM(6, 2, config)
    embed, action = torch.randn(3, 8, 6), torch.randn(3, 8, 2)
    first = torch.zeros(3, 8, dtype=torch.bool)
    first[:, 5] = True
    h, _, post, _ = rssm.observe(embed, action, first, torch.Generator().manual_seed(0))
    h2, _, post2, _ = rssm.observe(embed[:, 5:], action[:, 5:], torch.ones(3, 3, dtype=torch.bool),
                                   torch.Generator().manual_seed(5))
    # At the episode start the state depends only on that step's observation, not on the earlier steps.
    assert torch.allclose(h[:, 5], h2[:, 0], atol=1e-6) and torch.allclose(post[:, 5], post2[:, 0], atol=1e-6)
    h3, _, _, _ = rssm.observe(embed, action, torch.zeros(3, 8, dtype=torch.bool), torch.Generator().manual_seed(0))
    assert not torch.allclose(h3[:, 5], h2[:, 0], atol=1e-3)


class RecordingSelector(UniformSelector):
    def __init__(self, seq_len):
        super().__init__(seq_len)
        self.sampled, self.fed = [], []

    def sample(self, batch_size, valid, rng):
        out = super().sample(batch_size, valid, rng)
        self.sampled.append(out.copy())
        return out

    def update(self, indices, feedback):
        super().update(indices, feedback)
        self.fed.append((indices.copy(), {k: np.array(v) for k, v in feedback.items()}))


def test_selector_returns_indices_and_receives_per_step_feedback():
    config = DreamerConfig.v3("smoke", prefill=64, train_ratio=8.0)
    selector = RecordingSelector(config.seq_len)
    agent = DreamerAgent(vec(Chain), config, 0, selector=selector)
    agent.learn(200, FakeRecorder())
    assert agent.updates()["world_model_updates"] == len(selector.sampled) == len(selector.fed) > 0
    for sampled, (indices, feedback) in zip(selector.sampled, selector.fed):
        assert np.array_equal(sampled, indices)
        assert set(feedback) == set(FEEDBACK)
        for value in feedback.values():
            assert value.shape == (config.batch_size, config.seq_len) and np.isfinite(value).all()
        assert (feedback["wm_loss"] > 0).all()
        # the flat rows of every replayed step, so a prioritiser need not rebuild them
        assert np.array_equal(feedback["rows"], agent.replay.rows_of(indices))
        # the components add up to the loss that is optimised: V3's KL terms are each clipped at the free bits
        # (β_dyn + β_rep) · max(KL, 1 nat), and "kl" is the raw KL before that floor
        assert (feedback["kl"] < config.free_bits).any()
        kl_term = (config.kl_dyn + config.kl_rep) * np.maximum(feedback["kl"], config.free_bits)
        np.testing.assert_allclose(feedback["decoder"] + feedback["reward"] + feedback["continue"] + kl_term,
                                   feedback["wm_loss"], rtol=1e-5, atol=1e-5)


def test_uniform_selector_rejects_misshapen_feedback():
    with pytest.raises(ValueError, match="expected"):
        UniformSelector(5).update(np.arange(3), {"wm_loss": np.zeros((3, 4))})


@pytest.mark.parametrize("space", [
    gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)}),
    gym.spaces.Box(0, 1, (5, 4), np.float32),
    gym.spaces.Box(0, 1, (8, 8, 3), np.float32),
    gym.spaces.Discrete(4),
])
def test_unknown_observation_space_is_a_clear_error(space):
    with pytest.raises(ValueError, match="Dreamer takes a 1-D Box"):
        check_spaces(space, gym.spaces.Discrete(2), DreamerConfig.v3("smoke"))


def test_bad_action_space_and_image_size_errors():
    obs = gym.spaces.Box(0, 1, (3,), np.float32)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        check_spaces(obs, gym.spaces.Box(-2, 2, (2,), np.float32), DreamerConfig.v3("smoke"))
    with pytest.raises(ValueError, match="Discrete or a 1-D Box"):
        check_spaces(obs, gym.spaces.MultiDiscrete([2, 2]), DreamerConfig.v3("smoke"))
    with pytest.raises(ValueError, match="not divisible"):
        check_spaces(gym.spaces.Box(0, 255, (12, 12, 3), np.uint8), gym.spaces.Discrete(2),
                     DreamerConfig.v3("smoke", cnn_stages=3))


@pytest.mark.parametrize("changes, match", [
    (dict(train_ratio=0), "train_ratio = 0 is not allowed"),
    (dict(train_ratio=-2.0), "train_ratio = -2.0"),
    (dict(capacity=8), "capacity = 8 is not allowed; it must hold at least one sequence"),
    (dict(version="v4"), "version = 'v4'"),
    (dict(head="gauss"), "head = 'gauss'"),
    (dict(batch_size=0), "batch_size = 0"),
    (dict(gamma=1.5), r"gamma = 1.5 is not allowed; it must be in \[0, 1\]"),
])
def test_bad_config_is_a_clear_error(changes, match):
    with pytest.raises(ValueError, match=match):
        DreamerConfig.v3("smoke").with_(**changes)


def test_presets_and_round_trip():
    with pytest.raises(ValueError, match="unknown Dreamer size preset 'huge'"):
        DreamerConfig.v3("huge")
    with pytest.raises(ValueError, match="unknown Dreamer hyper-parameters"):
        DreamerConfig.from_dict({"nope": 1})
    v2 = DreamerConfig.v2("paper")
    assert (v2.kl_dyn, v2.kl_rep) == pytest.approx((0.08, 0.02))          # α = 0.8, β = 0.1
    assert v2.head == "normal" and not v2.symlog_inputs and v2.return_norm == "none"
    assert DreamerConfig.v2("paper", domain="dmc").free_bits == 1.0
    assert DreamerConfig.v3("paper").size.deter == 4096
    for config in (DreamerConfig.v3("small"), v2, DreamerConfig.v3("xs", train_ratio=3.0)):
        assert DreamerConfig.from_dict(config.as_dict()) == config


def test_v2_small_on_novgrid_takes_the_piloted_rates_and_discount_and_nothing_else_moves():
    from otta_lib.agents.dreamer.config import V2_SMALL_ATARI

    small, paper = DreamerConfig.v2("small"), DreamerConfig.v2("paper")
    assert (small.wm_lr, small.actor_lr, small.critic_lr) == pytest.approx(
        tuple(10 * getattr(paper, f) for f in ("wm_lr", "actor_lr", "critic_lr")))   # V2's Atari rates x10
    assert small.gamma == 0.95 and paper.gamma == 0.999
    assert small.train_ratio == 4.0 and DreamerConfig.v3("small").train_ratio == 32.0  # each its own pilot's
    assert {f: getattr(small, f) for f in V2_SMALL_ATARI} == V2_SMALL_ATARI
    # the rest of V2's algorithm is the paper preset's; only the sizes and the schedule differ
    schedule = ("size", "batch_size", "seq_len", "horizon", "train_ratio", "prefill", "capacity")
    same = {f for f in small.as_dict() if f not in schedule and f not in V2_SMALL_ATARI}
    assert {f: getattr(small, f) for f in same} == {f: getattr(paper, f) for f in same}
    # DMC (continuous) small keeps V2's DMC column; an explicit override still wins
    dmc_small, dmc_paper = DreamerConfig.v2("small", domain="dmc"), DreamerConfig.v2("paper", domain="dmc")
    assert (dmc_small.wm_lr, dmc_small.gamma) == (dmc_paper.wm_lr, dmc_paper.gamma) == (3e-4, 0.99)
    assert DreamerConfig.v2("small", gamma=0.999).gamma == 0.999


def test_corridor_toy_has_vector_and_pixel_forms():
    assert check_spaces(Corridor(pixels=True).observation_space, gym.spaces.Discrete(2),
                        DreamerConfig.v3("smoke")) == "pixels"


def test_v3_small_is_the_defaults_with_the_piloted_rates_and_ratio_and_nothing_else():
    from otta_lib.agents.dreamer.config import V3_SMALL

    small, default = DreamerConfig.v3("small"), DreamerConfig()
    assert default.with_(**V3_SMALL) == small
    assert (default.wm_lr, default.actor_lr, default.critic_lr, default.train_ratio) == (1e-4, 3e-5, 3e-5, 8.0)
    assert (small.wm_lr, small.actor_lr, small.critic_lr) == pytest.approx((1e-3, 3e-4, 3e-4))  # the paper's x10
    assert small.updates_per_env_step() == pytest.approx(32.0 / (16 * 32))
    # the paper-sized presets keep the paper's rates
    assert (DreamerConfig.v3("xs").wm_lr, DreamerConfig.v3("paper").actor_lr) == (1e-4, 3e-5)
