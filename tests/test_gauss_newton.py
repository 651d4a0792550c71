"""The Gauss–Newton Fisher-vector product (``fvp="gauss_newton"``) is the KL's Hessian at θ_old:
it equals the double-backprop product on the scheme policies (MLP, CNN, GRU; categorical and
Gaussian heads; shared, centralized and concurrent), with and without a mask, and a TRPO step
made with it equals one made with double backprop.  float64 throughout, so that a mismatch is
not hidden in round-off."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch.distributions import Categorical, Independent, Normal, kl_divergence

from madrl_fast.algos.gauss_newton import GaussNewtonProduct, group_mean_weights, mean_weights
from madrl_fast.algos.trpo_step import (
    TRPOStepConfig,
    _group_flat,
    _grouped_fvp,
    _grouped_gauss_newton_fvp,
    grouped_trpo_step,
    make_fisher_vector_product,
    trpo_step,
)
from madrl_fast.nets import flat_params
from madrl_fast.schemes import build_scheme_policy

VECTOR = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
IMAGE = gym.spaces.Box(0.0, 1.0, (7, 7, 2), np.float32)
DISCRETE = gym.spaces.Discrete(4)
BOX = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
AGENTS, ENVS, STEPS = 3, 4, 5


def _policy(scheme: str, kind: str, obs_space: gym.spaces.Box, action_space: gym.Space):
    torch.manual_seed(0)
    policy = build_scheme_policy(scheme, kind, obs_space, action_space, AGENTS, (8,)).double()
    with torch.no_grad():  # move off the near-uniform initial head: a generic θ_old
        for p in policy.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return policy


def _batch(policy, kind: str, obs_space: gym.spaces.Box, action_space: gym.Space):
    """Inputs for ``policy``: observation rows, or GRU sequences over (STEPS, ENVS, AGENTS)."""
    gen = torch.Generator().manual_seed(1)
    if kind != "gru":
        return torch.rand(ENVS * STEPS, AGENTS, *obs_space.shape, generator=gen).double()
    obs = torch.rand(STEPS, ENVS, AGENTS, *obs_space.shape, generator=gen).double()
    if isinstance(action_space, gym.spaces.Discrete):
        prev = torch.randint(0, action_space.n, (STEPS, ENVS, AGENTS), generator=gen)
    else:
        prev = torch.randn(STEPS, ENVS, AGENTS, *action_space.shape, generator=gen).double()
    starts = torch.rand(STEPS, ENVS, AGENTS, generator=gen) < 0.2
    state = torch.randn(ENVS, AGENTS, policy.hidden_size, generator=gen).double()
    return {"obs": obs, "prev_actions": prev, "starts": starts, "initial_state": state}


def _call(net, b):
    return net(**b) if isinstance(b, dict) else net(b)


def _products(policy, dist_fn, batch, mask, vectors):
    """Both products of every vector (damping 0)."""
    out = {}
    for method in ("autograd", "gauss_newton"):
        fvp = make_fisher_vector_product(
            policy, dist_fn, batch, TRPOStepConfig(fvp=method, cg_damping=0.0), mask
        )
        out[method] = [fvp(v) for v in vectors]
    return out


CASES = [
    ("shared", "mlp", VECTOR, DISCRETE),
    ("shared", "mlp", VECTOR, BOX),
    ("shared", "cnn", IMAGE, DISCRETE),
    ("shared", "cnn", IMAGE, BOX),
    ("shared", "gru", VECTOR, DISCRETE),
    ("shared", "gru", VECTOR, BOX),
    ("centralized", "mlp", VECTOR, DISCRETE),
    ("centralized", "mlp", VECTOR, BOX),
]


@pytest.mark.parametrize("masked", [False, True])
@pytest.mark.parametrize("scheme, kind, obs_space, action_space", CASES)
def test_equals_the_double_backprop_product(scheme, kind, obs_space, action_space, masked):
    policy = _policy(scheme, kind, obs_space, action_space)
    batch = _batch(policy, kind, obs_space, action_space)

    def dist_fn(net, b):
        dist = _call(net, b)
        return Independent(dist, 1) if scheme == "centralized" else dist

    with torch.no_grad():
        shape = dist_fn(policy, batch).batch_shape
    mask = None
    if masked:  # padded entries: some rows, with values that must not count
        mask = torch.rand(shape, generator=torch.Generator().manual_seed(2)) < 0.6
    n = flat_params(policy).numel()
    gen = torch.Generator().manual_seed(3)
    vectors = [torch.randn(n, generator=gen, dtype=torch.float64) for _ in range(3)]
    products = _products(policy, dist_fn, batch, mask, vectors)
    for a, b in zip(products["autograd"], products["gauss_newton"], strict=True):
        assert a.norm() > 0
        torch.testing.assert_close(b, a, rtol=1e-9, atol=1e-12 * a.abs().max().item())


def test_a_mask_drops_the_padded_entries():
    policy = _policy("shared", "mlp", VECTOR, DISCRETE)
    obs = _batch(policy, "mlp", VECTOR, DISCRETE)
    mask = torch.zeros(obs.shape[:2], dtype=torch.bool)
    mask[:7] = True
    padded = obs.clone()
    padded[7:] = 50.0  # padding: finite, far from the data
    v = torch.randn(flat_params(policy).numel(), dtype=torch.float64)
    config = TRPOStepConfig(fvp="gauss_newton", cg_damping=0.0)
    masked = make_fisher_vector_product(policy, _call, padded, config, mask)(v)
    alone = make_fisher_vector_product(policy, _call, obs[:7], config)(v)
    torch.testing.assert_close(masked, alone)


def test_the_gaussian_fisher_is_one_over_var_on_the_mean_and_two_over_var_on_sigma():
    """One row, z = (μ, σ) as the parameters themselves: Jᵀ M J is M."""
    mu = torch.tensor([0.3, -1.0], dtype=torch.float64, requires_grad=True)
    sigma = torch.tensor([0.5, 2.0], dtype=torch.float64, requires_grad=True)
    dist = Independent(Normal(mu[None], sigma[None]), 1)
    product = GaussNewtonProduct(dist, [mu, sigma], torch.ones(1, dtype=torch.float64))
    v_mu = torch.tensor([1.0, 1.0], dtype=torch.float64)
    v_sigma = torch.tensor([1.0, -1.0], dtype=torch.float64)
    f_mu, f_sigma = product([v_mu, v_sigma])
    var = sigma.detach() ** 2
    torch.testing.assert_close(f_mu, v_mu / var)
    torch.testing.assert_close(f_sigma, 2.0 * v_sigma / var)
    # and the KL's own Hessian says the same
    old = Independent(Normal(mu.detach()[None], sigma.detach()[None]), 1)
    flat = torch.cat([mu.detach(), sigma.detach()])

    def kl(x):
        return kl_divergence(old, Independent(Normal(x[None, :2], x[None, 2:]), 1)).sum()

    hessian = torch.autograd.functional.hessian(kl, flat)
    torch.testing.assert_close(torch.cat([f_mu, f_sigma]), hessian @ torch.cat([v_mu, v_sigma]))


def test_the_categorical_fisher_is_diag_p_minus_p_p():
    logits = torch.tensor([[0.5, -0.2, 1.0]], dtype=torch.float64, requires_grad=True)
    product = GaussNewtonProduct(
        Categorical(logits=logits), [logits], torch.ones(1, dtype=torch.float64)
    )
    v = torch.tensor([[1.0, 2.0, -0.5]], dtype=torch.float64)
    p = torch.softmax(logits.detach(), -1)[0]
    (got,) = product([v])
    torch.testing.assert_close(got[0], (torch.diag(p) - torch.outer(p, p)) @ v[0])


@pytest.mark.parametrize("kind, action_space", [("mlp", BOX), ("mlp", DISCRETE), ("gru", BOX)])
def test_grouped_product_equals_double_backprop(kind, action_space):
    policy = _policy("concurrent", kind, VECTOR, action_space)
    batch = _batch(policy, kind, VECTOR, action_space)
    params = [p for p in policy.parameters()]
    gen = torch.Generator().manual_seed(4)
    v = _group_flat([torch.randn(p.shape, generator=gen, dtype=p.dtype) for p in params], AGENTS)
    with torch.no_grad():
        old = _call(policy, batch)
    mask = torch.rand(old.batch_shape, generator=gen) < 0.7
    dist = _call(policy, batch)
    weights = group_mean_weights(dist.batch_shape, mask, torch.float64)
    gauss_newton = _grouped_gauss_newton_fvp(GaussNewtonProduct(dist, params, weights), params, 0)
    m = mask.to(torch.float64).reshape(-1, AGENTS)
    kl = (kl_divergence(old, _call(policy, batch)).reshape(-1, AGENTS) * m).sum(0) / m.sum(0)
    autograd = _grouped_fvp(kl.sum(), params, 0.0)
    torch.testing.assert_close(gauss_newton(v), autograd(v), rtol=1e-9, atol=1e-13)


def _step_problem(scheme: str, kind: str, action_space: gym.Space):
    policy = _policy(scheme, kind, VECTOR, action_space)
    batch = _batch(policy, kind, VECTOR, action_space)
    with torch.no_grad():
        dist = _call(policy, batch)
        actions = dist.sample()
        old_log_probs = dist.log_prob(actions)
    advantages = torch.randn(old_log_probs.shape, dtype=torch.float64)
    return policy, batch, actions, advantages, old_log_probs


@pytest.mark.parametrize("kind, action_space", [("mlp", DISCRETE), ("gru", BOX)])
def test_a_trpo_step_with_it_equals_the_double_backprop_step(kind, action_space):
    policy, batch, actions, advantages, old_log_probs = _step_problem("shared", kind, action_space)
    results = {}
    for method in ("autograd", "gauss_newton"):
        net = copy.deepcopy(policy)
        # 5 CG iterations: short of the residual tolerance, whose stop (one iteration more
        # or less) a round-off difference could flip
        config = TRPOStepConfig(fvp=method, cg_damping=1e-3, cg_iters=5)
        info = trpo_step(net, _call, batch, actions, advantages, old_log_probs, config)
        assert info["status"] == "accepted"
        results[method] = (flat_params(net), info)
    (a, info_a), (b, info_b) = results["autograd"], results["gauss_newton"]
    assert not torch.equal(a, flat_params(policy))
    torch.testing.assert_close(b, a, rtol=1e-9, atol=1e-12)
    assert info_b["kl"] == pytest.approx(info_a["kl"], rel=1e-8)
    assert info_b["backtracks"] == info_a["backtracks"]


def test_a_grouped_step_with_it_equals_the_double_backprop_step():
    policy, batch, actions, advantages, old_log_probs = _step_problem("concurrent", "mlp", BOX)
    params = {}
    for method in ("autograd", "gauss_newton"):
        net = copy.deepcopy(policy)
        config = TRPOStepConfig(fvp=method, cg_damping=1e-3, cg_iters=5)
        info = grouped_trpo_step(net, _call, batch, actions, advantages, old_log_probs, config)
        assert info["accepted"] == AGENTS
        params[method] = flat_params(net)
    torch.testing.assert_close(params["gauss_newton"], params["autograd"], rtol=1e-9, atol=1e-12)


def test_bad_input_is_refused():
    logits = torch.zeros(4, 3, dtype=torch.float64, requires_grad=True)
    with pytest.raises(ValueError, match="weights"):
        GaussNewtonProduct(Categorical(logits=logits), [logits], torch.ones(3))
    bern = torch.distributions.Bernoulli(logits=logits)
    with pytest.raises(TypeError, match="fvp='autograd'"):
        GaussNewtonProduct(bern, [logits], torch.ones(4, 3))
    with pytest.raises(ValueError, match="fvp"):
        TRPOStepConfig(fvp="gauss")  # type: ignore[arg-type]
    assert TRPOStepConfig().fvp == "autograd"  # the default stays: other round-off
    w = mean_weights(torch.Size([2, 3]), None, torch.float64)
    assert w.shape == (2, 3) and w.sum().item() == pytest.approx(1.0)


def test_subsampled_products_are_those_of_the_kept_rows():
    """--cg-subsample with Gauss–Newton: the products run on the rows the subsample keeps (a
    forward pass of their own), and the step equals the double-backprop one on the same rows."""
    policy, batch, actions, advantages, old_log_probs = _step_problem("shared", "mlp", DISCRETE)
    kept = []

    def first_rows(obs, fraction):
        kept.append(int(fraction * len(obs)))
        return obs[: kept[-1]]

    results = {}
    for method in ("autograd", "gauss_newton"):
        net = copy.deepcopy(policy)
        config = TRPOStepConfig(fvp=method, cg_iters=5, fvp_subsample=0.5)
        info = trpo_step(
            net, _call, batch, actions, advantages, old_log_probs, config, subsample_fn=first_rows
        )
        assert info["status"] == "accepted"
        results[method] = flat_params(net)
    assert kept == [10, 10]
    torch.testing.assert_close(results["gauss_newton"], results["autograd"], rtol=1e-9, atol=1e-12)
