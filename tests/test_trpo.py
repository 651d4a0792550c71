"""TRPO update core: conjugate gradient, Fisher-vector products, trust region and line search.

The policies are defined here (linear softmax, linear Gaussian with a state-independent log-std),
and KL divergences are recomputed from closed forms rather than through the module under test.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import pytest
import torch
from torch import Tensor, nn
from torch.distributions import Categorical, Distribution, Independent, Normal

from madrl_fast.algos.trpo_step import (
    TRPOStepConfig,
    conjugate_gradient,
    grouped_conjugate_gradient,
    grouped_trpo_step,
    make_fisher_vector_product,
    trpo_step,
)
from madrl_fast.nets import make_policy
from madrl_fast.schemes import ConcurrentPolicy

# ---------------------------------------------------------------------------------------------
# Tiny policies and closed-form KLs.
# ---------------------------------------------------------------------------------------------


class LinearSoftmax(nn.Module):
    """logits = W o + b."""

    def __init__(self, obs_dim: int, n_actions: int):
        super().__init__()
        self.linear = nn.Linear(obs_dim, n_actions)


class LinearGaussian(nn.Module):
    """mean = W o + b, state-independent log-std (initialised at 0, as in spec 5.3)."""

    def __init__(self, obs_dim: int, act_dim: int):
        super().__init__()
        self.mean = nn.Linear(obs_dim, act_dim)
        self.log_std = nn.Parameter(torch.zeros(act_dim))


def categorical_dist(policy: nn.Module, obs: Tensor) -> Distribution:
    return Categorical(logits=policy.linear(obs))  # batch shape obs.shape[:-1]


def gaussian_dist(policy: nn.Module, obs: Tensor) -> Distribution:
    return Independent(Normal(policy.mean(obs), policy.log_std.exp()), 1)


def categorical_kl(old_logits: Tensor, new_logits: Tensor) -> Tensor:
    """mean over rows of Σ_a p_old(a) (log p_old(a) − log p_new(a))."""
    old_logp = torch.log_softmax(old_logits, -1)
    new_logp = torch.log_softmax(new_logits, -1)
    return (old_logp.exp() * (old_logp - new_logp)).sum(-1).mean()


def gaussian_kl(mu0: Tensor, log_std0: Tensor, mu1: Tensor, log_std1: Tensor) -> Tensor:
    """mean over rows of the diagonal-Gaussian KL(N0 ‖ N1), summed over action dimensions."""
    var0, var1 = (2 * log_std0).exp(), (2 * log_std1).exp()
    per_dim = log_std1 - log_std0 + (var0 + (mu0 - mu1) ** 2) / (2 * var1) - 0.5
    return per_dim.sum(-1).mean()


def policy_kl(kind: str, old: nn.Module, new: nn.Module, obs: Tensor) -> float:
    with torch.no_grad():
        if kind == "categorical":
            return categorical_kl(old.linear(obs), new.linear(obs)).item()
        return gaussian_kl(old.mean(obs), old.log_std, new.mean(obs), new.log_std).item()


def flat(policy: nn.Module) -> Tensor:
    return torch.cat([p.detach().reshape(-1) for p in policy.parameters()])


def make_problem(
    kind: str, seed: int = 0, n: int = 512, dtype: torch.dtype = torch.float64
) -> dict[str, Any]:
    """A random policy, observations (n, 4), actions sampled from it and random advantages."""
    torch.manual_seed(seed)
    if kind == "categorical":
        policy, dist_fn = LinearSoftmax(4, 5).to(dtype), categorical_dist
    else:
        policy, dist_fn = LinearGaussian(4, 2).to(dtype), gaussian_dist
    obs = torch.randn(n, 4, dtype=dtype)
    with torch.no_grad():
        dist = dist_fn(policy, obs)
        actions = dist.sample()  # (n,) or (n, 2)
        old_log_probs = dist.log_prob(actions)  # (n,)
    advantages = torch.randn(n, dtype=dtype)
    advantages = (advantages - advantages.mean()) / advantages.std()
    return dict(
        policy=policy,
        dist_fn=dist_fn,
        batch=obs,
        actions=actions,
        advantages=advantages,
        old_log_probs=old_log_probs,
    )


def surrogate_of(problem: dict[str, Any]) -> float:
    with torch.no_grad():
        dist = problem["dist_fn"](problem["policy"], problem["batch"])
        ratio = (dist.log_prob(problem["actions"]) - problem["old_log_probs"]).exp()
        return (ratio * problem["advantages"]).mean().item()


# ---------------------------------------------------------------------------------------------
# Conjugate gradient.
# ---------------------------------------------------------------------------------------------


def test_conjugate_gradient_solves_spd_system() -> None:
    torch.manual_seed(0)
    m = torch.randn(10, 10, dtype=torch.float64)
    A = m @ m.T + torch.eye(10, dtype=torch.float64)  # (10, 10) symmetric positive-definite
    b = torch.randn(10, dtype=torch.float64)
    calls = []

    def Avp(v: Tensor) -> Tensor:
        calls.append(1)
        return A @ v

    x = conjugate_gradient(Avp, b, iters=10)
    assert len(calls) <= 10
    torch.testing.assert_close(x, torch.linalg.solve(A, b), rtol=0, atol=1e-6)


def test_conjugate_gradient_returns_the_product_of_its_solution() -> None:
    torch.manual_seed(3)
    m = torch.randn(6, 6, dtype=torch.float64)
    A = m @ m.T + torch.eye(6, dtype=torch.float64)
    b = torch.randn(6, dtype=torch.float64)
    for iters in (2, 6):  # a partial solution too: A x of that x, not b
        x, Ax = conjugate_gradient(lambda v: A @ v, b, iters=iters, with_product=True)
        torch.testing.assert_close(x, conjugate_gradient(lambda v: A @ v, b, iters=iters))
        torch.testing.assert_close(Ax, A @ x)
    blocks = torch.stack([A, 2 * A])
    B = torch.stack([b, -b])
    x, Ax = grouped_conjugate_gradient(
        lambda v: torch.einsum("gij,gj->gi", blocks, v), B, iters=3, with_product=True
    )
    torch.testing.assert_close(Ax, torch.einsum("gij,gj->gi", blocks, x))


def test_conjugate_gradient_stops_early() -> None:
    calls = []

    def Avp(v: Tensor) -> Tensor:
        calls.append(1)
        return 3.0 * v

    b = torch.arange(1.0, 6.0, dtype=torch.float64)
    torch.testing.assert_close(conjugate_gradient(Avp, b, iters=10), b / 3.0)
    assert len(calls) == 1  # A = 3 I: one step is exact, then the residual is 0
    assert torch.equal(conjugate_gradient(Avp, torch.zeros(5), iters=10), torch.zeros(5))
    assert len(calls) == 1  # b = 0 needs no product at all


# ---------------------------------------------------------------------------------------------
# Fisher-vector products against an explicit Hessian of the mean KL.
# ---------------------------------------------------------------------------------------------


def tiny_categorical() -> tuple[nn.Module, Tensor, Tensor]:
    """Linear softmax over 3 actions from 2 features: 9 parameters, and the KL's Hessian (9, 9)."""
    torch.manual_seed(1)
    policy = LinearSoftmax(2, 3).double()
    obs = torch.randn(20, 2, dtype=torch.float64)
    theta_old = flat(policy)  # (9,): weight (3, 2) then bias (3,), the parameters() order
    old_logits = policy.linear(obs).detach()

    def mean_kl(theta: Tensor) -> Tensor:
        weight, bias = theta[:6].view(3, 2), theta[6:]
        return categorical_kl(old_logits, obs @ weight.T + bias)

    hessian = torch.autograd.functional.hessian(mean_kl, theta_old)
    return policy, obs, hessian


def test_autograd_fvp_equals_kl_hessian_times_v() -> None:
    policy, obs, hessian = tiny_categorical()
    assert torch.linalg.eigvalsh(hessian).max() > 1e-2  # a non-trivial Fisher
    config = TRPOStepConfig(cg_damping=0.1)
    fvp = make_fisher_vector_product(policy, categorical_dist, obs, config)
    torch.manual_seed(2)
    for _ in range(3):
        v = torch.randn(9, dtype=torch.float64)
        torch.testing.assert_close(fvp(v), hessian @ v + 0.1 * v, rtol=1e-10, atol=1e-12)


def test_finite_difference_fvp_approximates_autograd() -> None:
    policy, obs, hessian = tiny_categorical()
    theta_old = flat(policy)
    config = TRPOStepConfig(fvp="finite_difference", cg_damping=1e-5)
    fvp = make_fisher_vector_product(policy, categorical_dist, obs, config)
    torch.manual_seed(3)
    for scale in (1e-3, 1.0, 1e3):  # ε adapts to ‖v‖
        v = scale * torch.randn(9, dtype=torch.float64)
        torch.testing.assert_close(fvp(v), hessian @ v + 1e-5 * v, rtol=1e-3, atol=1e-12 * scale)
    assert torch.equal(flat(policy), theta_old)  # every probe restores θ_old exactly


def test_finite_difference_fvp_float32_mlp() -> None:
    # The probe size is relative to ‖θ‖; a fixed absolute 1e-5 step loses ~3 % to round-off here.
    torch.manual_seed(4)
    net = nn.Sequential(nn.Linear(20, 64), nn.Tanh(), nn.Linear(64, 5))
    obs = torch.randn(2000, 20)

    def dist_fn(policy: nn.Module, o: Tensor) -> Distribution:
        return Categorical(logits=policy(o))

    v = 0.01 * torch.randn(flat(net).numel())
    # The autograd product first: the finite-difference probes write into the parameters, which
    # invalidates an autograd graph built before them.
    exact = make_fisher_vector_product(net, dist_fn, obs, TRPOStepConfig())(v)
    finite = TRPOStepConfig(fvp="finite_difference")
    approx = make_fisher_vector_product(net, dist_fn, obs, finite)(v)
    assert ((approx - exact).norm() / exact.norm()).item() < 1e-2


# ---------------------------------------------------------------------------------------------
# The TRPO step.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("fvp", ["autograd", "finite_difference"])
@pytest.mark.parametrize("kind", ["categorical", "gaussian"])
def test_step_respects_trust_region_and_improves(kind: str, fvp: str, dtype: torch.dtype) -> None:
    problem = make_problem(kind, dtype=dtype)
    old_policy = copy.deepcopy(problem["policy"])
    before = surrogate_of(problem)
    config = TRPOStepConfig(max_kl=0.01, fvp=fvp)
    info = trpo_step(**problem, config=config)
    assert info["status"] == "accepted" and info["step_accepted"]
    kl = policy_kl(kind, old_policy, problem["policy"], problem["batch"])
    slack = 1e-9 if dtype == torch.float64 else 1e-5
    assert 0.1 * config.max_kl < kl <= config.max_kl + slack  # a real step, inside the region
    assert kl == pytest.approx(info["kl"], rel=1e-3)
    after = surrogate_of(problem)
    assert after > before
    assert info["surrogate_before"] == pytest.approx(before, abs=1e-5)
    assert info["surrogate_after"] == pytest.approx(after, abs=1e-5)
    assert info["grad_norm"] > 0 and info["expected_improvement"] > 0
    assert info["step_norm"] == pytest.approx((flat(problem["policy"]) - flat(old_policy)).norm())


@pytest.mark.parametrize("kind", ["categorical", "gaussian"])
def test_tiny_trust_region(kind: str) -> None:
    # With Δ tiny the quadratic model is exact: the full step lands on the KL boundary (then
    # each backtrack scales the KL by 0.8²) and the linear prediction of the improvement holds.
    problem = make_problem(kind, seed=5)
    old_policy = copy.deepcopy(problem["policy"])
    max_kl = 1e-6
    info = trpo_step(**problem, config=TRPOStepConfig(max_kl=max_kl))
    assert info["step_accepted"] and info["backtracks"] <= 1
    kl = policy_kl(kind, old_policy, problem["policy"], problem["batch"])
    assert kl <= max_kl * (1 + 1e-9)
    assert kl == pytest.approx(max_kl * 0.64 ** info["backtracks"], rel=2e-2)
    predicted = 0.8 ** info["backtracks"] * info["expected_improvement"]
    assert info["improvement"] == pytest.approx(predicted, rel=2e-2)


def test_natural_gradient_direction() -> None:
    # Δ tiny: θ_new − θ_old must be parallel to F⁻¹ g (F the KL Hessian), not to g.
    policy, obs, hessian = tiny_categorical()
    theta_old = flat(policy)
    torch.manual_seed(6)
    with torch.no_grad():
        dist = categorical_dist(policy, obs)
        actions = dist.sample()
        old_log_probs = dist.log_prob(actions)
    advantages = torch.randn(20, dtype=torch.float64)
    logits = policy.linear(obs)
    ratio = (Categorical(logits=logits).log_prob(actions) - old_log_probs).exp()
    g = torch.cat(
        [
            t.reshape(-1)
            for t in torch.autograd.grad(
                (ratio * advantages).mean(), [policy.linear.weight, policy.linear.bias]
            )
        ]
    )
    # The softmax is invariant to shifting all logits, so F is singular: use the pseudo-inverse.
    natural = torch.linalg.pinv(hessian, hermitian=True, rtol=1e-10) @ g
    config = TRPOStepConfig(max_kl=1e-8, cg_iters=20, cg_damping=0.0)
    info = trpo_step(policy, categorical_dist, obs, actions, advantages, old_log_probs, config)
    assert info["step_accepted"]
    step = flat(policy) - theta_old
    cosine = torch.dot(step, natural) / (step.norm() * natural.norm())
    assert cosine.item() > 1 - 1e-6
    assert torch.dot(step, g) / (step.norm() * g.norm()) < 0.99  # and g itself differs


def test_masked_batch_ignores_padding() -> None:
    torch.manual_seed(7)
    T, B = 6, 4
    lengths = torch.tensor([6, 4, 2, 5])
    mask = torch.arange(T)[:, None] < lengths[None, :]  # (T, B) bool, True on valid steps
    policy = LinearSoftmax(3, 5).double()
    obs = torch.randn(T, B, 3, dtype=torch.float64)
    with torch.no_grad():
        dist = categorical_dist(policy, obs)  # batch shape (T, B)
        actions = dist.sample()  # (T, B)
        old_log_probs = dist.log_prob(actions)  # (T, B)
    advantages = torch.randn(T, B, dtype=torch.float64)
    padded_other = torch.where(mask, advantages, 1e3 * torch.randn(T, B, dtype=torch.float64))
    config = TRPOStepConfig()

    def run(o: Tensor, a: Tensor, adv: Tensor, logp: Tensor, m: Tensor | None) -> Tensor:
        p = copy.deepcopy(policy)
        info = trpo_step(p, categorical_dist, o, a, adv, logp, config, mask=m)
        assert info["step_accepted"]
        return flat(p)

    base = run(obs, actions, advantages, old_log_probs, mask)
    assert torch.equal(run(obs, actions, padded_other, old_log_probs, mask), base)
    weights = run(obs, actions, advantages, old_log_probs, mask.double())
    torch.testing.assert_close(weights, base, rtol=0, atol=1e-12)
    # Same as an unmasked step on only the valid rows, flattened to (N_valid,).
    valid = run(obs[mask], actions[mask], advantages[mask], old_log_probs[mask], None)
    torch.testing.assert_close(valid, base, rtol=0, atol=1e-10)


def test_zero_advantages_leave_policy_unchanged() -> None:
    problem = make_problem("categorical")
    theta_old = flat(problem["policy"])
    problem["advantages"] = torch.zeros_like(problem["advantages"])
    info = trpo_step(**problem, config=TRPOStepConfig())
    assert info["status"] == "zero_gradient" and not info["step_accepted"]
    assert info["grad_norm"] == 0.0 and info["kl"] == 0.0
    assert torch.equal(flat(problem["policy"]), theta_old)


def test_non_finite_advantages_are_reported() -> None:
    problem = make_problem("gaussian")
    theta_old = flat(problem["policy"])
    problem["advantages"][3] = float("nan")
    info = trpo_step(**problem, config=TRPOStepConfig())
    assert info["status"] == "non_finite_surrogate" and not info["step_accepted"]
    assert torch.equal(flat(problem["policy"]), theta_old)


@pytest.mark.parametrize("away", ["far", "stuck"])
def test_failed_line_search_restores_parameters(away: str) -> None:
    # A dist_fn that, at any θ ≠ θ_old, either jumps far away (every candidate breaks the KL
    # bound) or stays at π_old (KL 0, but the surrogate does not improve).  Either way the full
    # step and exactly max_backtracks shrunken ones are tried, then undone.
    problem = make_problem("categorical")
    theta_old = flat(problem["policy"])
    logits_old = problem["policy"].linear(problem["batch"]).detach()  # (n, 5)
    probes = []

    def jumpy_dist(policy: nn.Module, obs: Tensor) -> Distribution:
        logits = policy.linear(obs)
        if not torch.equal(flat(policy), theta_old):
            probes.append(1)
            far = logits + 50.0 * torch.arange(5, dtype=logits.dtype)
            logits = far if away == "far" else logits_old
        return Categorical(logits=logits)

    problem["dist_fn"] = jumpy_dist
    info = trpo_step(**problem, config=TRPOStepConfig(max_backtracks=3))
    assert info["status"] == "line_search_failed" and not info["step_accepted"]
    assert info["backtracks"] == 3 and len(probes) == 4
    assert info["surrogate_after"] == info["surrogate_before"] and info["kl"] == 0.0
    assert torch.equal(flat(problem["policy"]), theta_old)


def test_subsampled_fisher_vector_products() -> None:
    problem = make_problem("gaussian", n=400)
    calls: list[tuple[int, float]] = []

    def first_rows(obs: Tensor, fraction: float) -> Tensor:
        calls.append((len(obs), fraction))
        return obs[: int(fraction * len(obs))]

    old_policy = copy.deepcopy(problem["policy"])
    trpo_step(**problem, config=TRPOStepConfig(), subsample_fn=first_rows)
    assert calls == []  # fraction 1: the whole batch, subsample_fn unused
    problem["policy"] = copy.deepcopy(old_policy)
    info = trpo_step(**problem, config=TRPOStepConfig(fvp_subsample=0.25), subsample_fn=first_rows)
    assert calls == [(400, 0.25)]
    assert info["step_accepted"]
    assert policy_kl("gaussian", old_policy, problem["policy"], problem["batch"]) <= 0.01 + 1e-9


def test_subsample_with_mask_returns_sub_mask() -> None:
    torch.manual_seed(8)
    T, B = 5, 6
    mask = torch.rand(T, B) < 0.7  # (T, B)
    policy = LinearSoftmax(3, 5).double()
    obs = torch.randn(T, B, 3, dtype=torch.float64)
    with torch.no_grad():
        dist = categorical_dist(policy, obs)
        actions = dist.sample()
        old_log_probs = dist.log_prob(actions)
    advantages = torch.randn(T, B, dtype=torch.float64)

    def sequences(o: Tensor, fraction: float) -> tuple[Tensor, Tensor]:
        keep = max(1, int(fraction * o.shape[1]))  # whole sequences: columns of (T, B)
        return o[:, :keep], mask[:, :keep]

    old_policy = copy.deepcopy(policy)
    info = trpo_step(
        policy, categorical_dist, obs, actions, advantages, old_log_probs,
        TRPOStepConfig(fvp_subsample=0.5), mask=mask, subsample_fn=sequences,
    )  # fmt: skip
    assert info["step_accepted"]
    with torch.no_grad():
        old_logp = torch.log_softmax(old_policy.linear(obs), -1)
        new_logp = torch.log_softmax(policy.linear(obs), -1)
        kl = (old_logp.exp() * (old_logp - new_logp)).sum(-1)[mask].mean().item()
    assert kl <= 0.01 + 1e-9


class Bandit(nn.Module):
    """A state-free softmax policy over 3 arms."""

    def __init__(self) -> None:
        super().__init__()
        self.logits = nn.Parameter(torch.zeros(3, dtype=torch.float64))


def bandit_dist(policy: nn.Module, n: int) -> Distribution:
    return Categorical(logits=policy.logits.expand(n, 3))  # batch shape (n,)


def test_bandit_learns_best_arm() -> None:
    torch.manual_seed(9)
    policy, n = Bandit(), 200
    for _ in range(30):
        with torch.no_grad():
            dist = bandit_dist(policy, n)
            actions = dist.sample()  # (n,)
            old_log_probs = dist.log_prob(actions)
        reward = (actions == 2).double()  # only arm 2 pays
        info = trpo_step(
            policy, bandit_dist, n, actions, reward - reward.mean(), old_log_probs, TRPOStepConfig()
        )
        assert info["kl"] <= 0.01 + 1e-12
    assert torch.softmax(policy.logits, -1)[2].item() > 0.9


def test_invalid_inputs() -> None:
    with pytest.raises(ValueError, match="max_kl"):
        TRPOStepConfig(max_kl=0.0)
    with pytest.raises(ValueError, match="fvp"):
        TRPOStepConfig(fvp="exact")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="fvp_subsample"):
        TRPOStepConfig(fvp_subsample=0.0)
    problem = make_problem("categorical", n=16)
    with pytest.raises(ValueError, match="advantages"):
        trpo_step(**{**problem, "advantages": problem["advantages"][:8]}, config=TRPOStepConfig())
    with pytest.raises(ValueError, match="actions"):  # (16, 1) would broadcast to (16, 16)
        trpo_step(**{**problem, "actions": problem["actions"][:, None]}, config=TRPOStepConfig())


# ---------------------------------------------------------------------------------------------
# Grouped TRPO (the concurrent scheme): G independent trust regions in one batched step.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fvp", ["autograd", "finite_difference"])
def test_grouped_step_equals_separate_steps(fvp: str) -> None:
    torch.manual_seed(0)
    G, N = 3, 64
    obs_space = gym.spaces.Box(-1.0, 1.0, (4,))
    # float64: CG amplifies float32 round-off, which would hide a real mismatch in tolerance
    bases = [
        make_policy("mlp", obs_space, gym.spaces.Discrete(3), hidden=(8,)).double()
        for _ in range(G)
    ]
    copies = [copy.deepcopy(b) for b in bases]
    policy = ConcurrentPolicy(bases, (4,))
    obs = torch.randn(N, G, 4, dtype=torch.float64)
    with torch.no_grad():
        dist = policy(obs)
        actions = dist.sample()
        old_log_probs = dist.log_prob(actions)
    # Group 1 gets zero advantages: it must stay put while the others move.
    advantages = torch.randn(N, G, dtype=torch.float64) * torch.tensor([1.0, 0.0, 2.0])
    config = TRPOStepConfig(max_kl=0.01, fvp=fvp, cg_damping=1e-3)
    info = grouped_trpo_step(
        policy, lambda net, b: net(b), obs, actions, advantages, old_log_probs, config
    )
    assert info["status"][1] == "zero_gradient" and info["kl"][1] == 0.0
    assert info["status"][0] == info["status"][2] == "accepted"
    assert max(info["kl"]) <= 0.01 * (1 + 1e-6)
    stacked = dict(policy.stacked.items())
    for j, single in enumerate(copies):
        step = trpo_step(
            single,
            lambda net, b: net(b),
            obs[:, j],
            actions[:, j],
            advantages[:, j],
            old_log_probs[:, j],
            config,
        )
        assert step["status"] == info["status"][j]
        assert step["kl"] == pytest.approx(info["kl"][j], rel=1e-6, abs=1e-12)
        for name, p in single.named_parameters():
            torch.testing.assert_close(stacked[name.replace(".", "__")][j], p.detach())


def test_grouped_conjugate_gradient_solves_each_block() -> None:
    torch.manual_seed(1)
    blocks = []
    for _ in range(3):
        m = torch.randn(5, 5, dtype=torch.float64)
        blocks.append(m @ m.T + 5 * torch.eye(5, dtype=torch.float64))
    A = torch.stack(blocks)  # (G, P, P)
    b = torch.randn(3, 5, dtype=torch.float64)
    b[1] = 0.0  # a converged row stays at x = 0
    x = grouped_conjugate_gradient(lambda v: torch.einsum("gij,gj->gi", A, v), b, iters=5)
    torch.testing.assert_close(x, torch.linalg.solve(A, b))


def test_grouped_step_needs_a_leading_group_axis() -> None:
    net = nn.Linear(3, 2)
    with pytest.raises(ValueError, match="group axis"):
        obs = torch.randn(4, 3)
        grouped_trpo_step(
            nn.Sequential(net, nn.Linear(2, 5)),
            lambda n, b: Categorical(logits=n(b)),
            obs,
            torch.zeros(4, dtype=torch.long),
            torch.ones(4),
            torch.zeros(4),
            TRPOStepConfig(),
        )
