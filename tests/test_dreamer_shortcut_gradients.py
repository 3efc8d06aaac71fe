"""The continuous-action (dynamics backprop) imagination's one-hot shortcut (networks.OneHotFeat / onehot_linear:
the first layers add up z's weight columns, and their backward sends the straight-through gradient to z) gives the
losses and gradients of the plain dense computation: an agent whose bottleneck is an identity of another type takes
the dense path (cat(h, z) into ordinary Linears), and both must agree to float32 rounding."""

import pytest
import torch

from otta_lib.agents.dreamer import DreamerAgent, DreamerConfig, IdentityBottleneck

from test_dreamer_toys import Chain, FakeRecorder, one_thread, vec  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")


class DenseIdentity(IdentityBottleneck):
    """The identity, but not an :class:`IdentityBottleneck` by type: imagination runs on dense states."""


def _agent(version, bottleneck):
    # Heads not zero-initialised: the reward's and the critic's gradients to the states are then not zero.
    config = (DreamerConfig.v3 if version == "v3" else DreamerConfig.v2)("smoke", prefill=64, zero_init_heads=False)
    agent = DreamerAgent(vec(lambda: Chain(continuous=True)), config, 3, bottleneck=bottleneck)
    agent.learn(64, FakeRecorder())             # prefill only: random actions, no update
    assert agent.wm_updates == 0
    return agent


def _close(a, b, what):
    a, b = a.detach(), b.detach()
    scale = max(float(a.abs().max()), float(b.abs().max()), 1e-12)
    assert torch.allclose(a, b, rtol=1e-4, atol=1e-5 * scale), (what, float((a - b).abs().max()), scale)


@pytest.mark.parametrize("version", ["v3", "v2"])
def test_dynamics_backprop_matches_the_dense_reference(version):
    fast, dense = _agent(version, None), _agent(version, DenseIdentity)
    assert not fast.discrete and fast.config.actor_grad_continuous == "dynamics"
    fast._update()
    dense._update()
    for name in ("actor_loss", "critic_loss", "wm_loss", "critic_value", "critic_value_max", "policy_entropy"):
        assert fast.last_metrics[name] == pytest.approx(dense.last_metrics[name], rel=1e-4, abs=1e-6), name
    grads = 0
    for net in ("actor", "critic"):
        for (key, p), q in zip(getattr(fast, net).named_parameters(), getattr(dense, net).parameters()):
            assert (p.grad is None) == (q.grad is None), (net, key)
            if p.grad is not None:
                _close(p.grad, q.grad, f"{net}.{key}")
                grads += bool(p.grad.abs().max() > 0)
    assert grads > 0
