"""Chapter 7's CEM bottleneck: the layer's shapes and mixture, L_orth per sample (and over the right axis), the
losses of each variant, interventions (an intervention moves the decoded image where its concept lives), each
variant over a whole smoke run on a concept-labelled NovGrid scene, and bad input as clear errors."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from otta_lib.agents.cbwm import CEMConfig, ConceptEmbeddingBottleneck, cem_factory, orthogonality
from otta_lib.agents.dreamer import DreamerAgent, DreamerConfig
from otta_lib.agents.dreamer.bottleneck import ACT, IMAGINE, BottleneckContext
from otta_lib.agents.dreamer.networks import ConvDecoder

from test_dreamer_toys import FakeRecorder, one_thread  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")


def layer(k=3, m=4, feat=10, seed=0, **kwargs):
    torch.manual_seed(seed)
    return ConceptEmbeddingBottleneck(feat, CEMConfig(concepts=k, embed=m, **kwargs))


def train(labels):
    return BottleneckContext("train", fields={"concepts": labels})


# ------------------------------------------------------------------------------------------ shapes and maths
def test_the_latent_is_k_plus_one_embeddings_and_each_is_its_probabilitys_mixture():
    cem = layer(k=3, m=4, feat=10)
    feat = torch.randn(2, 5, 10)
    latent, aux = cem(feat, IMAGINE)
    assert cem.out_dim == latent.shape[-1] == (3 + 1) * 4 and latent.shape[:2] == (2, 5) and aux == {}
    # the same maths written out, concept by concept
    w, b = cem.context.weight, cem.context.bias
    for i in range(3):
        rows = slice(i * 8, (i + 1) * 8)
        both = F.leaky_relu(feat @ w[rows].T + b[rows], 0.01)
        plus, minus = both[..., :4], both[..., 4:]
        p = torch.sigmoid(cem.prob(both)).squeeze(-1)
        torch.testing.assert_close(cem.probabilities(feat)[..., i], p)
        torch.testing.assert_close(latent[..., i * 4:(i + 1) * 4], p[..., None] * plus + (1 - p[..., None]) * minus)
    torch.testing.assert_close(latent[..., 12:], F.leaky_relu(cem.residual(feat), 0.01))


def test_forcing_a_concept_gives_its_active_or_inactive_embedding_and_leaves_the_others():
    cem = layer(k=3, m=4)
    feat = torch.randn(6, 10)
    plain = cem(feat, ACT)[0]
    on = cem(feat, BottleneckContext("act", interventions={1: 1.0}))[0]
    off = cem(feat, BottleneckContext("act", interventions={1: 0.0}))[0]
    both = F.leaky_relu(cem.context(feat), 0.01).unflatten(-1, (3, 8))
    torch.testing.assert_close(on[:, 4:8], both[:, 1, :4])
    torch.testing.assert_close(off[:, 4:8], both[:, 1, 4:])
    keep = [*range(0, 4), *range(8, 16)]
    torch.testing.assert_close(on[:, keep], plain[:, keep])
    torch.testing.assert_close(off[:, keep], plain[:, keep])


# ------------------------------------------------------------------------------------------ orthogonality
def test_orthogonality_is_zero_for_orthogonal_and_one_for_parallel_embeddings_per_sample():
    r = torch.tensor([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])                     # (B=2, m=3)
    orthogonal = torch.tensor([[[0.0, 1.0, 0.0], [0.0, 0.0, 3.0]],           # (B, k=2, m)
                               [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]])
    parallel = torch.stack([torch.stack([2 * r[0], -r[0]]), torch.stack([r[1], 5 * r[1]])])
    torch.testing.assert_close(orthogonality(orthogonal, r), torch.zeros(2))
    torch.testing.assert_close(orthogonality(parallel, r), torch.ones(2))
    mixed = torch.stack([orthogonal[0], parallel[1]])                        # one of each, in one batch
    torch.testing.assert_close(orthogonality(mixed, r), torch.tensor([0.0, 1.0]))


def _batch_axis_orthogonality(concepts, residual):
    """The author's version: cosine over the *batch* axis (each embedding coordinate across samples)."""
    cos = F.cosine_similarity(concepts, residual.unsqueeze(-2).expand_as(concepts), dim=0)
    return cos.abs().mean()


def test_orthogonality_normalises_over_the_embedding_axis_not_the_batch():
    # each sample's concept embedding is orthogonal to its own residual, but across the batch every coordinate
    # of the concept moves exactly with (or against) the residual's: the batch-axis cosine calls that parallel
    r = torch.tensor([[1.0, 1.0], [1.0, -1.0]])
    c = torch.tensor([[[1.0, -1.0]], [[1.0, 1.0]]])
    assert float(_batch_axis_orthogonality(c, r)) == pytest.approx(1.0)
    torch.testing.assert_close(orthogonality(c, r), torch.zeros(2))
    # and the layer's loss is the per-sample one, on its own embeddings and residual
    cem = layer(k=3, m=4, variant="bwm-o", beta_orth=0.5)
    feat = torch.randn(4, 7, 10)
    latent, aux = cem(feat, train(torch.zeros(4, 7, 3)))
    embeddings, residual = latent[..., :12].unflatten(-1, (3, 4)), latent[..., 12:]
    torch.testing.assert_close(aux["orth"], 0.5 * orthogonality(embeddings, residual))
    assert not torch.allclose(aux["orth"].mean(), 0.5 * _batch_axis_orthogonality(
        embeddings.reshape(-1, 3, 4), residual.reshape(-1, 4)))


# ------------------------------------------------------------------------------------------ losses per variant
@pytest.mark.parametrize("variant, losses", [("bwm", set()), ("bwm-o", {"orth"}), ("cbwm", {"concept", "orth"})])
def test_each_variant_has_its_losses_per_replayed_step_and_none_outside_training(variant, losses):
    cem = layer(variant=variant, beta_con=2.0)
    feat, labels = torch.randn(4, 6, 10), torch.randint(0, 2, (4, 6, 3)).float()
    _, aux = cem(feat, train(labels))
    assert set(aux) == losses and all(v.shape == (4, 6) for v in aux.values())
    if "concept" in aux:
        logits = torch.logit(cem.probabilities(feat))
        expected = 2.0 * F.binary_cross_entropy_with_logits(logits, labels, reduction="none").mean(-1)
        torch.testing.assert_close(aux["concept"], expected, rtol=1e-4, atol=1e-5)
    assert cem(feat, IMAGINE)[1] == {} and cem(feat, ACT)[1] == {}


def test_the_three_variants_start_from_the_same_parameters_at_one_seed():
    states = [layer(variant=v, seed=3).state_dict() for v in ("bwm", "bwm-o", "cbwm")]
    for other in states[1:]:
        for name, value in states[0].items():
            if isinstance(value, torch.Tensor):
                torch.testing.assert_close(other[name], value)


def test_training_interventions_replace_probabilities_by_labels_and_resume_from_the_state_dict():
    feat, labels = torch.randn(8, 5, 10), torch.randint(0, 2, (8, 5, 3)).float()
    always = layer(variant="cbwm", train_intervention=1.0)
    forced = always(feat, BottleneckContext("act", interventions={i: 0.0 for i in range(3)}))[0]  # shape check
    latent = always(feat, train(labels))[0]
    both = F.leaky_relu(always.context(feat), 0.01).unflatten(-1, (3, 8))
    expected = labels[..., None] * both[..., :4] + (1 - labels[..., None]) * both[..., 4:]
    torch.testing.assert_close(latent[..., :12], expected.flatten(-2))
    assert forced.shape == latent.shape
    # with CEM's 0.25 about a quarter of the probabilities are replaced; the draws resume from the state dict
    sometimes = layer(variant="cbwm", train_intervention=0.25)
    state = sometimes.state_dict()
    first = sometimes(feat, train(labels))[0]
    again = layer(variant="cbwm", train_intervention=0.25, seed=9)
    again.load_state_dict(state)
    torch.testing.assert_close(again(feat, train(labels))[0], first)
    plain = sometimes(feat, IMAGINE)[0]
    changed = (first[..., :12] - plain[..., :12]).unflatten(-1, (3, 4)).abs().sum(-1) > 0
    assert 0.1 < changed.float().mean() < 0.45


# ------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("labels, message", [
    (torch.zeros(2, 3, 4), r"the concept labels have 4 concepts per step .* built for 3"),
    (torch.full((2, 3, 3), 0.5), r"concept labels must be 0 or 1, got \[0.5\]"),
    (torch.tensor([[[0.0, 2.0, 1.0]]]), r"concept labels must be 0 or 1, got \[2.0\] \(concept 1"),
])
def test_bad_labels_are_clear_errors(labels, message):
    cem = layer(variant="cbwm")
    with pytest.raises(ValueError, match=message):
        cem(torch.randn(*labels.shape[:-1], 10), train(labels))


def test_a_cbwm_trained_without_labels_is_a_clear_error():
    with pytest.raises(ValueError, match=r"learns from the batch's 'concepts' labels.*fields: \[\]"):
        layer(variant="cbwm")(torch.randn(2, 10), BottleneckContext("train"))


@pytest.mark.parametrize("kwargs, message", [
    ({"concepts": 0}, r"CEMConfig.concepts = 0 is not allowed; it must be a positive int"),
    ({"concepts": 3, "embed": 2.5}, r"CEMConfig.embed = 2.5 .* positive int"),
    ({"concepts": 3, "variant": "cbm"}, r"CEMConfig.variant = 'cbm' .* \('bwm', 'bwm-o', 'cbwm'\)"),
    ({"concepts": 3, "beta_orth": -1.0}, r"CEMConfig.beta_orth = -1.0 .* >= 0"),
    ({"concepts": 3, "train_intervention": 1.5}, r"CEMConfig.train_intervention = 1.5 .* \[0, 1\]"),
    ({"concepts": 3, "variant": "bwm", "train_intervention": 0.25}, r"only 'cbwm' intervenes in training"),
])
def test_bad_configuration_names_the_value_and_what_is_allowed(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CEMConfig(**kwargs)


def test_a_task_without_concepts_is_a_clear_error():
    from otta_lib.agents.cbwm.seams import OPTIONS, seams

    control = SimpleNamespace(is_control=True, agent="cbwm", novelty="WalkerThighIncrease")
    with pytest.raises(ValueError, match=r"WalkerThighIncrease is a dm_control task, which has no concept labels"):
        seams(control, None, dict(OPTIONS), variant="cbwm")
    grid = SimpleNamespace(is_control=False, agent="cbwm", novelty="SpatialSceneBlocked")
    with pytest.raises(ValueError, match=r"unknown concepts \['see_teapot'\]; allowed: \['see_key_blue'"):
        seams(grid, None, {**OPTIONS, "cbwm_concepts": ["see_teapot"]}, variant="cbwm")


def test_an_agent_on_an_env_without_concept_labels_is_a_clear_error():
    from test_dreamer_toys import Chain, vec

    agent = DreamerAgent(vec(Chain), DreamerConfig.v3("smoke", prefill=16), 0,
                         bottleneck=cem_factory(CEMConfig(concepts=2, embed=4)),
                         info_fields={"concepts": ((2,), np.float32)})
    with pytest.raises(ValueError, match=r"info field 'concepts' is not in the env's info of sub-env 0"):
        agent.learn(10, FakeRecorder())


# ------------------------------------------------------------------------------------------ interventions decode
def test_an_intervention_changes_the_decoded_image_in_its_concepts_region_more_than_elsewhere():
    """A CEM and a conv decoder trained briefly (about ten seconds) on images whose top-left quadrant is red when
    concept 0 holds and whose bottom-right is blue when concept 1 does. The latent encodes the concepts only
    noisily, and training intervenes with CEM's probability 0.25, so the decoder learns to read each concept from
    its embedding (what CEM's training-time interventions are for). Forcing concept 0 off where it holds fades
    the red square out; forcing it on where it does not fades it in; either changes that quadrant far more than
    the rest of the image."""
    torch.manual_seed(0)
    cem = ConceptEmbeddingBottleneck(12, CEMConfig(concepts=2, embed=4, variant="cbwm", train_intervention=0.25))
    decoder = ConvDecoder(cem.out_dim, (16, 16, 3), 2, DreamerConfig.v3("smoke"))
    mix = torch.randn(2, 12)
    opt = torch.optim.Adam([*cem.parameters(), *decoder.parameters()], lr=3e-3)

    def batch(n):
        labels = torch.randint(0, 2, (n, 2)).float()
        image = torch.full((n, 16, 16, 3), -0.5)
        image[:, :8, :8, 0] += labels[:, :1, None]          # red top-left (+1 -> 0.5) where concept 0 holds
        image[:, 8:, 8:, 2] += labels[:, 1:, None]          # blue bottom-right: concept 1
        return labels @ mix + 1.5 * torch.randn(n, 12), labels, image

    for _ in range(300):
        feat, labels, image = batch(64)
        latent, aux = cem(feat, train(labels))
        loss = ((decoder(latent) - image) ** 2).sum((-3, -2, -1)).mean() + sum(v.mean() for v in aux.values())
        opt.zero_grad()
        loss.backward()
        opt.step()

    with torch.no_grad():
        feat, labels, _ = batch(256)
        before = decoder(cem(feat, ACT)[0])
        off = decoder(cem(feat, BottleneckContext("act", interventions={0: 0.0}))[0])
        on = decoder(cem(feat, BottleneckContext("act", interventions={0: 1.0}))[0])
    region = torch.zeros(16, 16, dtype=torch.bool)
    region[:8, :8] = True
    red = {}
    for name, forced, rows in (("off", off, labels[:, 0] == 1), ("on", on, labels[:, 0] == 0)):
        change = (forced[rows] - before[rows]).abs().mean((0, -1))                      # (16, 16)
        inside, outside = float(change[region].mean()), float(change[~region].mean())
        assert inside > 3 * outside, (name, inside, outside)
        red[name] = float(before[rows][:, :8, :8, 0].mean()), float(forced[rows][:, :8, :8, 0].mean())
    assert red["off"][1] < red["off"][0] - 0.3     # faded out
    assert red["on"][1] > red["on"][0] + 0.05      # faded in


# ------------------------------------------------------------------------------------------ whole smoke runs
def scene_agent(agent: str, **kwargs):
    """The family's agent of ``agent`` on SpatialSceneBlocked (pixels, smoke), its sub-envs in a plain
    DummyVecEnv (the test after the smoke runs goes through ``family.build``)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from otta_lib.agents.dreamer import family
    from otta_lib.experiments.spec import RunSpec
    from otta_lib.novgrid import make_novgrid_env

    agent_kwargs = {"preset": "smoke", "observation": "pixels", "prefill": 100, "train_ratio": 16.0, **kwargs}
    if agent != "dreamerv3":
        agent_kwargs.setdefault("cbwm_embed", 4)
    spec = RunSpec("cbwm-test", "SpatialSceneBlocked", 8, 150, 150, agent=agent, agent_kwargs=agent_kwargs,
                   n_envs=2)
    config = spec.agent_config()

    def make():
        env = make_novgrid_env(spec.novelty, spec.env, spec.size, injection_step=spec.pre_steps)
        for wrapper in family._wrappers(spec, config):
            env = wrapper(env)
        return env

    seams = family.variant(agent).seams(spec, config.dreamer, dict(config.options))
    return spec, DreamerAgent(DummyVecEnv([make] * spec.n_envs), config.dreamer, spec.seed, **seams)


@pytest.mark.parametrize("agent", ["dreamerv3", "bwm", "bwm-o", "cbwm"])
def test_each_variant_over_a_whole_smoke_run(agent):
    from otta_lib.agents.dreamer.bottleneck import IdentityBottleneck
    from otta_lib.novgrid.concepts import CONCEPT_NAMES

    spec, dreamer = scene_agent(agent)
    recorder = FakeRecorder()
    dreamer.learn(spec.total_steps, recorder)
    assert dreamer.env_steps == 300 and dreamer.wm_updates > 0 and recorder.calls == 150
    assert np.isfinite(dreamer.last_metrics["wm_loss"])
    k = len(CONCEPT_NAMES)
    if agent == "dreamerv3":
        assert type(dreamer.wm.bottleneck) is IdentityBottleneck and not dreamer.info_fields
        return
    assert dreamer.wm.bottleneck.config.variant == agent and dreamer.wm.bottleneck.out_dim == (k + 1) * 4
    stored = dreamer.replay.extra["concepts"]
    assert stored.shape[-1] == k and set(np.unique(stored)) <= {0.0, 1.0} and stored.any()
    # the scene's labels are real: the agent starts seeing its bowl, the plate or the cabinet
    _, batch = dreamer.replay.sample(4, dreamer.rng)
    fields = {"concepts": torch.from_numpy(batch["concepts"])}
    with torch.no_grad():
        obs = dreamer._obs_tensor(batch["obs"])
        h, z, _, _ = dreamer.wm.rssm.observe(dreamer.wm.encoder(obs), torch.from_numpy(batch["action"]),
                                             torch.from_numpy(batch["is_first"]), torch.Generator().manual_seed(0))
        _, aux = dreamer.wm.latent(h, z, BottleneckContext("train", fields=fields))
    assert set(aux) == {"bwm": set(), "bwm-o": {"orth"}, "cbwm": {"concept", "orth"}}[agent]
    image = np.zeros((56, 56, 3), np.uint8)
    with dreamer.intervene({0: 1.0}):
        assert dreamer.decode(image)[0].shape == (56, 56, 3)
    dreamer.close()


def test_a_cbwm_run_through_the_familys_build_stores_the_concepts_of_every_reset():
    """Through the runner's own path (the novelty-injection VecEnv wrapper): SB3's VecEnv.__init__ once gave the
    wrapper an empty ``reset_infos`` of its own, hiding the sub-envs', and the run stopped at its first reset."""
    from otta_lib.agents import base
    from otta_lib.agents.dreamer import family

    spec, _ = scene_agent("cbwm")
    run = family.build(spec, spec.agent_config())
    try:
        run.learn(200, FakeRecorder())
        dreamer, infos = run.agent, run.venv.reset_infos
        assert len(infos) == spec.n_envs and all(info["concepts"].shape == dreamer.info_fields["concepts"][0]
                                                 for info in infos)
        assert dreamer.replay.extra["concepts"].any()
    finally:
        base.close(run)
