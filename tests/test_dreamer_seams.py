"""The seams chapters 5 (DOPS, Curious Replay) and 7 (CBWM) build on, each through a short whole run: rows and
world-model loss components reach the selector, a batch drawn from several samplers says which drew each row,
per-sample weights scale the world-model loss, a behaviour split's own feedback reaches the selector, the env's
extra info fields round-trip through replay and checkpoint and reach the bottleneck with its mode, and an
intervention changes the decoded observation. Bad input is a clear error."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from otta_lib.agents.dreamer import DreamerAgent, DreamerConfig, IdentityBottleneck, UniformSelector
from otta_lib.agents.dreamer import family as dreamer_family
from otta_lib.agents.dreamer.bottleneck import Bottleneck
from otta_lib.agents.dreamer.replay import Draw, MixtureSelector, SequenceReplay

from test_dreamer_replay import RecordingSelector as Recording
from test_dreamer_toys import Chain, FakeRecorder, one_thread, vec  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")
CONFIG = DreamerConfig.v3("smoke", prefill=64, train_ratio=8.0)


# ------------------------------------------------------------------------------------ samplers and weights
class SourceSplit:
    """Everything to both, remembering which sampler drew each imagined trajectory's start."""

    def __init__(self):
        self.sources = []

    def __call__(self, batch):
        self.sources.append(None if batch.source is None else batch.source.clone())
        return batch, batch


def test_a_mixture_draws_its_counts_and_every_row_says_which_sampler_drew_it():
    parts = [Recording(CONFIG.seq_len), Recording(CONFIG.seq_len)]
    split = SourceSplit()
    agent = DreamerAgent(vec(Chain), CONFIG, 0, selector=MixtureSelector(parts, [6, 2]), behaviour_split=split)
    agent.learn(150, FakeRecorder())
    assert len(parts[0].sampled) == len(parts[1].sampled) == agent.wm_updates > 0
    assert all(len(d) == 6 for d in parts[0].sampled) and all(len(d) == 2 for d in parts[1].sampled)
    # each part is told about its own rows only, and the split sees the sampler of each of the B x T starts
    for (indices, feedback), drawn in zip(parts[1].fed, parts[1].sampled):
        assert np.array_equal(indices, drawn) and feedback["wm_loss"].shape == (2, CONFIG.seq_len)
    expected = torch.from_numpy(np.repeat([0] * 6 + [1] * 2, CONFIG.seq_len))
    assert split.sources and all(torch.equal(s, expected) for s in split.sources)


def test_a_mixture_refuses_counts_that_are_not_the_batch():
    with pytest.raises(ValueError, match=r"draws \[6, 1\] = 7 rows, the batch is 8"):
        DreamerAgent(vec(Chain), CONFIG, 0, selector=MixtureSelector(
            [UniformSelector(CONFIG.seq_len)] * 2, [6, 1])).learn(150, FakeRecorder())
    with pytest.raises(ValueError, match="one count per selector"):
        MixtureSelector([UniformSelector(4)], [1, 2])


class Weighted(UniformSelector):
    """Uniform, with the given per-sample weights."""

    def __init__(self, seq_len, weight):
        super().__init__(seq_len)
        self.weight = weight

    def sample(self, batch_size, valid, rng):
        return Draw(super().sample(batch_size, valid, rng), weight=self.weight)


@pytest.mark.parametrize("shape", ["rows", "steps"])
def test_sample_weights_scale_the_world_model_loss_as_specified(shape):
    weight = np.linspace(0.0, 2.0, CONFIG.batch_size).astype(np.float32)
    if shape == "steps":
        weight = np.outer(weight, np.linspace(1.0, 0.5, CONFIG.seq_len)).astype(np.float32)
    selector = Recording(CONFIG.seq_len)
    agent = DreamerAgent(vec(Chain), CONFIG, 0, selector=selector)
    agent.learn(100, FakeRecorder())
    agent.replay.selector = Weighted(CONFIG.seq_len, weight)
    _, batch = agent.replay.sample(CONFIG.batch_size, agent.rng)
    feedback = agent.world_model_step(batch)[3]
    per_step = feedback["wm_loss"]
    expected = (per_step * (weight[:, None] if weight.ndim == 1 else weight)).mean()
    assert agent.last_metrics["wm_loss"] == pytest.approx(float(expected), rel=1e-5)
    assert agent.last_metrics["wm_loss"] != pytest.approx(float(per_step.mean()), rel=1e-3)


def test_sample_weights_of_the_wrong_shape_are_refused():
    agent = DreamerAgent(vec(Chain), CONFIG, 0, selector=Weighted(CONFIG.seq_len, np.ones(3)))
    with pytest.raises(ValueError, match=r"sample weights have shape \(3,\), expected \(8,\) or \(8, 16\)"):
        agent.learn(100, FakeRecorder())


# ------------------------------------------------------------------------------------ the split's feedback
class PrioritySplit:
    """Sends back, per imagined trajectory, its start's index (a value the test can predict)."""

    def __init__(self, name="priority", length=None):
        self.name, self.length = name, length

    def __call__(self, batch):
        n = self.length or batch.size
        return batch, batch, {self.name: batch.start_index[:n].double() * 10.0}


def test_a_splits_feedback_reaches_the_selector_for_the_rows_its_trajectories_started_from():
    selector = Recording(CONFIG.seq_len)
    agent = DreamerAgent(vec(Chain), CONFIG, 0, selector=selector, behaviour_split=PrioritySplit())
    agent.learn(120, FakeRecorder())
    assert selector.fed
    expected = 10.0 * np.arange(CONFIG.batch_size * CONFIG.seq_len).reshape(CONFIG.batch_size, CONFIG.seq_len)
    for _, feedback in selector.fed:
        np.testing.assert_array_equal(feedback["priority"], expected)
        assert "td_error" in feedback and "wm_loss" in feedback


@pytest.mark.parametrize("split, message", [
    (PrioritySplit(name="td_error"), "'td_error' is one of the agent's own"),
    (PrioritySplit(length=5), r"has shape \(5,\), expected one value per imagined trajectory, \(128,\)"),
])
def test_a_splits_feedback_that_clashes_or_is_misshapen_is_refused(split, message):
    with pytest.raises(ValueError, match=message):
        DreamerAgent(vec(Chain), CONFIG, 0, behaviour_split=split).learn(120, FakeRecorder())


# ------------------------------------------------------------------------------ extra fields from the info
class WithConcepts(gym.Wrapper):
    """info["concepts"]: the observation's first two entries and whether it is the episode's first step."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, {**info, "concepts": np.array([obs[0], obs[1], 1.0], np.float32)}

    def step(self, action):
        obs, reward, term, trunc, info = self.env.step(action)
        return obs, reward, term, trunc, {**info, "concepts": np.array([obs[0], obs[1], 0.0], np.float32)}


FIELDS = {"concepts": ((3,), np.float32)}


def test_info_fields_are_stored_per_step_and_returned_in_every_batch():
    agent = DreamerAgent(vec(lambda: WithConcepts(Chain())), CONFIG, 0, info_fields=FIELDS)
    agent.learn(150, FakeRecorder())
    _, batch = agent.replay.sample(CONFIG.batch_size, agent.rng)
    concepts = batch["concepts"]
    assert concepts.shape == (CONFIG.batch_size, CONFIG.seq_len, 3)
    # each row's labels are those of its own observation, the episode's first rows included
    np.testing.assert_array_equal(concepts[..., :2], batch["obs"][..., :2])
    np.testing.assert_array_equal(concepts[..., 2], batch["is_first"].astype(np.float32))
    assert batch["is_first"].any()


def test_info_fields_round_trip_through_a_checkpoint(tmp_path):
    agent = DreamerAgent(vec(lambda: WithConcepts(Chain())), CONFIG, 0, info_fields=FIELDS)
    agent.learn(100, FakeRecorder())
    agent.save(tmp_path / "a.ckpt", FakeRecorder())
    resumed = DreamerAgent(vec(lambda: WithConcepts(Chain())), CONFIG, 0, info_fields=FIELDS)
    resumed._restore(tmp_path / "a.ckpt", FakeRecorder())
    np.testing.assert_array_equal(resumed.replay.extra["concepts"], agent.replay.extra["concepts"])
    assert resumed.replay.extra["concepts"].any()
    plain = DreamerAgent(vec(lambda: WithConcepts(Chain())), CONFIG, 0)
    with pytest.raises(ValueError, match=r"stores extra fields \['concepts'\], this one \[\]"):
        plain._restore(tmp_path / "a.ckpt", FakeRecorder())


def test_an_info_field_the_env_does_not_give_is_a_clear_error():
    agent = DreamerAgent(vec(Chain), CONFIG, 0, info_fields={"colour": ((1,), np.float32)})
    with pytest.raises(ValueError, match=r"info field 'colour' is not in the env's info of sub-env 0"):
        agent.learn(10, FakeRecorder())


def test_the_replay_refuses_extra_values_it_was_not_built_for():
    replay = SequenceReplay(64, 1, (4,), np.float32, 2, 8, extra_fields=FIELDS)
    row = (np.arange(1), np.zeros((1, 4)), np.zeros((1, 2)), np.zeros(1), np.ones(1, bool), np.zeros(1, bool))
    with pytest.raises(ValueError, match=r"extra fields \['colour'\] given, the replay stores \['concepts'\]"):
        replay.add(*row, {"colour": np.zeros((1, 1))})
    with pytest.raises(ValueError, match=r"'concepts' has shape \(1, 2\), expected \(1, 3\)"):
        replay.add(*row, {"concepts": np.zeros((1, 2))})
    with pytest.raises(ValueError, match="would shadow a replay column"):
        SequenceReplay(64, 1, (4,), np.float32, 2, 8, extra_fields={"reward": ((1,), np.float32)})


# ------------------------------------------------------------------------------ the bottleneck's context
class ConceptProbe(Bottleneck):
    """Two concepts read off the latent (p = sigmoid(W feat)), mixed back in as p·c⁺ + (1-p)·c⁻ beside the
    latent; a per-step BCE against the first two labels of ``info["concepts"]``. Records every call's context."""

    concepts = 2

    def __init__(self, feat_dim):
        super().__init__()
        self.prob = nn.Linear(feat_dim, 2)
        self.active, self.inactive = nn.Parameter(torch.randn(2, 4)), nn.Parameter(torch.randn(2, 4))
        self.out_dim = feat_dim + 8
        self.calls = []

    def forward(self, feat, context):
        self.calls.append((context.mode, {k: tuple(v.shape) for k, v in context.fields.items()},
                           dict(context.interventions)))
        p = torch.sigmoid(self.prob(feat))
        for index, value in context.interventions.items():
            p = p.clone()
            p[..., index] = value
        mixed = p[..., None] * self.active + (1 - p[..., None]) * self.inactive
        aux = {}
        if "concepts" in context.fields:
            labels = context.fields["concepts"][..., :2]
            aux["concept"] = nn.functional.binary_cross_entropy(p, labels, reduction="none").sum(-1)
        return torch.cat([feat, mixed.flatten(-2)], -1), aux


def test_the_bottleneck_gets_the_batchs_fields_and_the_mode_and_its_per_step_loss_reaches_the_selector():
    selector = Recording(CONFIG.seq_len)
    agent = DreamerAgent(vec(lambda: WithConcepts(Chain())), CONFIG, 0, selector=selector, bottleneck=ConceptProbe,
                         info_fields=FIELDS)
    agent.learn(120, FakeRecorder())
    calls = agent.wm.bottleneck.calls
    modes = {mode for mode, _, _ in calls}
    assert modes == {"train", "imagine", "act"}
    train = [fields for mode, fields, _ in calls if mode == "train"]
    assert train and all(f == {"concepts": (CONFIG.batch_size, CONFIG.seq_len, 3)} for f in train)
    assert all(fields == {} for mode, fields, _ in calls if mode != "train")
    assert all("aux/concept" in feedback and feedback["aux/concept"].shape == (CONFIG.batch_size, CONFIG.seq_len)
               for _, feedback in selector.fed)


def test_an_intervention_changes_the_decoded_observation_and_only_inside_its_block():
    agent = DreamerAgent(vec(lambda: WithConcepts(Chain())), CONFIG, 0, bottleneck=ConceptProbe,
                         info_fields=FIELDS)
    agent.learn(120, FakeRecorder())
    obs = np.eye(4, dtype=np.float32)[1]
    before = agent.decode(obs)[0]
    with agent.intervene({0: 1.0}):
        on = agent.decode(obs)[0]
        action, _ = agent.act(obs, None, deterministic=True)
    with agent.intervene({0: 0.0}):
        off = agent.decode(obs)[0]
    assert on.shape == off.shape == (4,) and not np.allclose(on, off)
    np.testing.assert_array_equal(agent.decode(obs)[0], before)       # the block left nothing behind
    assert ("act", {}, {0: 1.0}) in agent.wm.bottleneck.calls
    assert isinstance(action, int)


@pytest.mark.parametrize("bottleneck, interventions, message", [
    (IdentityBottleneck, {0: 1.0}, "the bottleneck IdentityBottleneck has no concepts"),
    (ConceptProbe, {2: 1.0}, r"concept index 2 is not in 0..1"),
    (ConceptProbe, {0: 1.5}, r"concept 0's forced probability 1.5 is not in \[0, 1\]"),
])
def test_a_bad_intervention_is_refused(bottleneck, interventions, message):
    agent = DreamerAgent(vec(lambda: WithConcepts(Chain())), CONFIG, 0, bottleneck=bottleneck)
    with pytest.raises(ValueError, match=message):
        with agent.intervene(interventions):
            pass


# ------------------------------------------------------------------------------ the family builds the seams
def test_every_dreamer_agent_is_a_variant_and_a_variant_builds_its_seams_from_agent_kwargs(monkeypatch):
    from otta_lib.agents import FAMILIES
    from otta_lib.experiments.presets import sweep

    assert set(FAMILIES["dreamer"].agents) == set(dreamer_family.VARIANTS)
    built = {}

    def seams(spec, config, options):
        built.update(options)
        return {"selector": MixtureSelector([UniformSelector(config.seq_len)] * 2,
                                            [config.batch_size - options["uniform"], options["uniform"]])}

    monkeypatch.setitem(dreamer_family.VARIANTS, "dreamerv3",
                        dreamer_family.Variant("v3", seams=seams, options={"uniform": 1}))
    spec = next(s for s in sweep("worldcloner", "smoke") if s.agent == "dreamerv2")
    from dataclasses import replace

    spec = replace(spec, agent="dreamerv3", agent_kwargs={"preset": "smoke", "uniform": 3})
    config = spec.agent_config()
    assert config.options == {"uniform": 3}
    agent = dreamer_family.build(spec, config)
    try:
        assert isinstance(agent.agent.replay.selector, MixtureSelector)
        assert agent.agent.replay.selector.counts == [config.dreamer.batch_size - 3, 3] and built == {"uniform": 3}
    finally:
        agent.close()
    with pytest.raises(ValueError, match=r"unknown dreamerv3 hyper-parameters \['uniforms'\]"):
        replace(spec, agent_kwargs={"uniforms": 3}).agent_config()
