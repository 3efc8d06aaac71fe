"""Dreamer's numerical pieces against hand-computed values."""

import math

import pytest
import torch

from otta_lib.agents.dreamer.maths import (ReturnNormalizer, TwoHot, categorical_kl, kl_loss, lambda_returns,
                                           sample_onehot, sample_onehot_index, symexp, symlog,
                                           unimix_logprobs)


def test_symlog_symexp_inverse_and_values():
    x = torch.tensor([-1e4, -3.0, -0.5, 0.0, 0.5, 3.0, 1e4], dtype=torch.float64)
    assert torch.allclose(symexp(symlog(x)), x, rtol=1e-10)
    assert symlog(torch.tensor(math.e - 1)).item() == pytest.approx(1.0)
    assert symlog(torch.tensor(-(math.e - 1))).item() == pytest.approx(-1.0)


def test_twohot_round_trip_and_weights():
    th = TwoHot(255)
    y = torch.tensor([-250.0, -1.3, 0.0, 0.7, 12.0, 3000.0])
    target = th.encode(y)
    assert torch.allclose(target.sum(-1), torch.ones(6))
    assert ((target > 0).sum(-1) <= 2).all()
    # A two-hot target's expected bin is exactly symlog(y); logits = log(target) decode back to y.
    assert torch.allclose(target @ th.bins, symlog(y), atol=1e-5)
    assert torch.allclose(th.mean(torch.log(target + 1e-12)), y, rtol=1e-4, atol=1e-4)
    assert th.bins[0] == -20 and th.bins[-1] == 20 and len(th.bins) == 255


def test_unimix_floor_and_normalisation():
    logits = torch.tensor([[50.0, -50.0, -50.0, -50.0]])
    logp = unimix_logprobs(logits, 0.01)
    assert torch.allclose(logp.exp().sum(-1), torch.ones(1))
    assert logp.exp().min().item() >= 0.01 / 4 - 1e-7
    assert unimix_logprobs(logits, 0.0).exp().min().item() < 1e-20


def test_straight_through_sample_is_onehot_with_prob_gradient():
    logits = torch.randn(5, 3, 4, requires_grad=True)
    sample = sample_onehot(torch.log_softmax(logits, -1), torch.Generator().manual_seed(0))
    assert torch.allclose(sample.detach().sum(-1), torch.ones(5, 3))
    assert torch.allclose(sample.detach(), sample.detach().round(), atol=1e-6)
    (sample * torch.arange(4.0)).sum().backward()
    assert logits.grad is not None and logits.grad.abs().sum() > 0


def test_onehot_samples_follow_the_probabilities_and_never_draw_a_zero_probability_class():
    probs = torch.tensor([0.5, 0.0, 0.2, 0.3, 0.0])
    logp = torch.log(probs).expand(200_000, 5)
    sample, index = sample_onehot_index(logp, torch.Generator().manual_seed(0))
    assert torch.equal(sample.argmax(-1, keepdim=True), index)
    counts = torch.bincount(index.flatten(), minlength=5).double()
    assert counts[1] == 0 and counts[4] == 0
    # 200k draws: each frequency's standard error is below 0.0012, so 0.005 is over 4 of them.
    torch.testing.assert_close(counts / counts.sum(), probs.double(), atol=5e-3, rtol=0)
    again = sample_onehot_index(logp, torch.Generator().manual_seed(0))[1]
    assert torch.equal(index, again)


def test_kl_free_bits_and_balance():
    post = torch.log_softmax(torch.tensor([[[[2.0, 0.0, 0.0]]], [[[0.1, 0.0, 0.0]]]]), -1)  # (2, 1, S=1, K=3)
    prior = torch.log_softmax(torch.zeros(2, 1, 1, 3), -1)
    raw = categorical_kl(post, prior)
    assert raw[0, 0] > 0.3 and raw[1, 0] < 0.01
    loss, dyn, rep = kl_loss(post, prior, 0.5, 0.1, free_bits=1.0)
    # Both raw KLs are below 1 nat: clipped to the free bits, so loss = (0.5 + 0.1) * 1 everywhere.
    assert torch.allclose(loss, torch.full((2, 1), 0.6))
    loss, _, _ = kl_loss(post, prior, 0.5, 0.1, free_bits=0.2)
    assert loss[0, 0].item() == pytest.approx(0.6 * raw[0, 0].item(), rel=1e-5)
    assert loss[1, 0].item() == pytest.approx(0.6 * 0.2, rel=1e-5)


def test_kl_balance_routes_gradients():
    post_logits = torch.tensor([[[[1.0, 0.0]]]], requires_grad=True)
    prior_logits = torch.tensor([[[[0.0, 1.0]]]], requires_grad=True)
    post, prior = torch.log_softmax(post_logits, -1), torch.log_softmax(prior_logits, -1)
    loss, _, _ = kl_loss(post, prior, dyn_scale=1.0, rep_scale=0.0, free_bits=0.0)
    loss.sum().backward()
    assert post_logits.grad.abs().sum() == 0 and prior_logits.grad.abs().sum() > 0


def test_lambda_returns_hand_computed():
    rewards = torch.tensor([[1.0], [2.0]])
    values = torch.tensor([[10.0], [20.0], [30.0]])
    discounts = torch.tensor([[0.9], [0.5]])
    lam = 0.8
    r1 = 2.0 + 0.5 * 30.0                                     # R_1 = r_1 + d_1 v_2 (bootstrap R_2 = v_2)
    r0 = 1.0 + 0.9 * ((1 - lam) * 20.0 + lam * r1)
    out = lambda_returns(rewards, values, discounts, lam)
    assert torch.allclose(out, torch.tensor([[r0], [r1]]))
    # λ = 0 is the one-step TD target; λ = 1 the discounted return plus bootstrap.
    assert torch.allclose(lambda_returns(rewards, values, discounts, 0.0), torch.tensor([[1 + 0.9 * 20], [r1]]))
    assert torch.allclose(lambda_returns(rewards, values, discounts, 1.0), torch.tensor([[1 + 0.9 * r1], [r1]]))


def test_percentile_normaliser_ema_and_floor():
    norm = ReturnNormalizer(decay=0.99, limit=1.0)
    assert norm.scale().item() == 1.0
    returns = torch.linspace(0.0, 100.0, 1001)
    norm.update(returns)
    # The EMA starts at 0: after one update each percentile is 1% of its value; the range 0.9 is floored to 1.
    assert norm.low.item() == pytest.approx(0.05, rel=1e-4) and norm.high.item() == pytest.approx(0.95, rel=1e-4)
    assert norm.scale().item() == 1.0
    for _ in range(2000):
        norm.update(returns)
    assert norm.scale().item() == pytest.approx(90.0, rel=1e-3)
    small = ReturnNormalizer(decay=0.0)
    small.update(torch.linspace(0.0, 0.5, 101))
    assert small.scale().item() == 1.0


@pytest.mark.parametrize("onehot_first", [False, True])
def test_onehot_linear_is_the_dense_linear_forward_and_backward(onehot_first):
    from otta_lib.agents.dreamer.networks import onehot_index, onehot_linear

    torch.manual_seed(0)
    stoch, classes, deter, n = 4, 5, 6, 7
    linear = torch.nn.Linear(deter + stoch * classes, 3).double()
    h = torch.randn(2, n, deter, dtype=torch.double, requires_grad=True)
    k = torch.randint(0, classes, (2, n, stoch))
    z = torch.nn.functional.one_hot(k, classes).reshape(2, n, stoch * classes).double().requires_grad_(True)
    index = onehot_index(z, classes)
    assert torch.equal(index, k + torch.arange(stoch) * classes)
    fast = onehot_linear(linear, h, z, index, onehot_first=onehot_first)
    dense = linear(torch.cat([z, h] if onehot_first else [h, z], -1))
    torch.testing.assert_close(fast, dense)
    weights = torch.randn_like(fast)
    grads_fast = torch.autograd.grad((fast * weights).sum(), (h, z, linear.weight))
    grads_dense = torch.autograd.grad((dense * weights).sum(), (h, z, linear.weight))
    for a, b in zip(grads_fast, grads_dense):
        torch.testing.assert_close(a, b)
