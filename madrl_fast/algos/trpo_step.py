"""Trust region policy optimisation: the update step of PS-TRPO (spec 5.4, paper Algorithm 1).

``madrl_fast.algos.trpo`` is the learner built on it (batches, baselines, schemes).

One call of ``trpo_step`` maximises the surrogate

    L(θ) = mean_i [ π_θ(a_i | o_i) / π_old(a_i | o_i) · Â_i ]

subject to the trust region  mean_i KL(π_old(·|o_i) ‖ π_θ(·|o_i)) ≤ Δ:

1. g = ∇L(θ_old), the policy gradient;
2. s ≈ F⁻¹ g by conjugate gradient, where F (the Fisher information, i.e. the Hessian of the mean
   KL at θ_old) is only touched through Fisher-vector products F·v (``fvp``: the Gauss–Newton
   form Jᵀ M J v, double backprop of the KL, or finite differences of its gradient);
3. the full step β·s with β = sqrt(2Δ / sᵀFs) puts the quadratic model of the KL on the boundary;
4. a backtracking line search shrinks the step by ``backtrack_ratio`` until the surrogate improves
   and the mean KL is within Δ; if no point passes, the old parameters are restored.

The step is architecture-agnostic: the caller passes ``dist_fn(policy, batch)``, which returns a
``torch.distributions.Distribution`` whose batch shape is the shape of the per-sample quantities
(``actions``' batch shape, ``advantages``, ``old_log_probs``, ``mask``): ``(N,)`` for pooled
agent-steps, ``(T, B)`` for padded recurrent sequences.  With a ``mask`` every mean (surrogate,
KL) is a masked mean, so padded entries have no effect (they must hold finite values).

Parameter sharing needs nothing special here: agents are just more rows of the batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor, nn
from torch.distributions import Distribution, kl_divergence

from madrl_fast import timing
from madrl_fast.algos.gauss_newton import GaussNewtonProduct, group_mean_weights, mean_weights
from madrl_fast.nets import flat_grad, flat_params, set_flat_params

DistFn = Callable[[nn.Module, Any], Distribution]
FVP_METHODS = ("autograd", "gauss_newton", "finite_difference")
SubsampleFn = Callable[[Any, float], Any]


@dataclass
class TRPOStepConfig:
    """Hyper-parameters of one TRPO update (defaults: spec 5.4)."""

    max_kl: float = 0.01
    """Trust-region radius Δ: bound on the mean KL(π_old ‖ π_θ) after the step."""
    cg_iters: int = 10
    """Conjugate-gradient iterations for s ≈ F⁻¹ g."""
    cg_damping: float = 1e-5
    """Damping added to the Fisher-vector product, F·v + damping·v (second library: 1e-2)."""
    backtrack_ratio: float = 0.8
    """Factor by which the line search shrinks the step after each rejected point."""
    max_backtracks: int = 15
    """Most shrinks of the step: the full step and up to this many shorter ones are tried."""
    fvp_subsample: float = 1.0
    """Fraction of the batch used for Fisher-vector products (needs a ``subsample_fn``)."""
    fvp: Literal["autograd", "gauss_newton", "finite_difference"] = "autograd"
    """Fisher-vector product: double backprop of the KL, Gauss–Newton Jᵀ M J v (the same
    matrix at θ_old in fewer passes, other round-off), or finite differences of the KL
    gradient."""
    fd_epsilon: float = 1e-5
    """Base epsilon of the finite-difference product (spec: 1e-5 on the recurrent path)."""

    def __post_init__(self) -> None:
        checks = {
            "max_kl": self.max_kl > 0,
            "cg_iters": self.cg_iters >= 1,
            "cg_damping": self.cg_damping >= 0,
            "backtrack_ratio": 0 < self.backtrack_ratio < 1,
            "max_backtracks": self.max_backtracks >= 0,
            "fvp_subsample": 0 < self.fvp_subsample <= 1,
            "fvp": self.fvp in FVP_METHODS,
            "fd_epsilon": self.fd_epsilon > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"TRPOStepConfig.{name}: invalid value {getattr(self, name)!r}")


# ---------------------------------------------------------------------------------------------
# Surrogate and mean KL.
# ---------------------------------------------------------------------------------------------


def _masked_mean(x: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of ``x`` over the entries where ``mask`` is set (weights, if float); scalar."""
    if mask is None:
        return x.mean()
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(torch.finfo(x.dtype).tiny)


def _surrogate(
    dist: Distribution,
    actions: Tensor,
    advantages: Tensor,
    old_log_probs: Tensor,
    mask: Tensor | None,
) -> Tensor:
    """L = mean[exp(log π_θ(a) − log π_old(a)) · Â]; scalar."""
    ratio = torch.exp(dist.log_prob(actions) - old_log_probs)  # batch shape
    return _masked_mean(ratio * advantages, mask)


def _mean_kl(old_dist: Distribution, dist: Distribution, mask: Tensor | None) -> Tensor:
    """mean KL(π_old ‖ π_θ); ``old_dist`` is detached, so only π_θ carries gradients."""
    return _masked_mean(kl_divergence(old_dist, dist), mask)


# ---------------------------------------------------------------------------------------------
# Conjugate gradient.
# ---------------------------------------------------------------------------------------------


def conjugate_gradient(
    Avp: Callable[[Tensor], Tensor],
    b: Tensor,
    iters: int,
    tol: float = 1e-10,
    with_product: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """Approximately solves A x = b for a symmetric positive-definite A known only through A·v.

    Args:
        Avp: the matrix-vector product v (P,) -> A v (P,).
        b: right-hand side (P,).
        iters: most iterations (= calls of ``Avp``); exact after P iterations in exact arithmetic.
        tol: stop once the squared residual ‖b − A x‖² falls below this.
        with_product: also return A x, accumulated from the products CG made (Σ α_k A p_k:
            A x without one more call of ``Avp``, equal to it up to round-off).

    Returns:
        x (P,), starting from x = 0 (with ``with_product``: ``(x, A x)``).  Stops early if the
        curvature pᵀAp along a search direction is not positive (A not positive-definite there,
        e.g. through round-off).
    """
    x = torch.zeros_like(b)
    Ax = torch.zeros_like(b) if with_product else None
    r = b.clone()  # residual b − A x
    p = b.clone()  # search direction, A-conjugate to the previous ones
    rr = torch.dot(r, r)
    for _ in range(iters):
        if rr < tol:
            break
        Ap = Avp(p)
        curvature = torch.dot(p, Ap)
        if not curvature > 0:
            break
        alpha = rr / curvature
        x = x + alpha * p
        if Ax is not None:
            Ax = Ax + alpha * Ap
        r = r - alpha * Ap
        rr_next = torch.dot(r, r)
        p = r + (rr_next / rr) * p
        rr = rr_next
    return (x, Ax) if Ax is not None else x


# ---------------------------------------------------------------------------------------------
# Fisher-vector product.
# ---------------------------------------------------------------------------------------------


def make_fisher_vector_product(
    policy: nn.Module,
    dist_fn: DistFn,
    batch: Any,
    config: TRPOStepConfig,
    mask: Tensor | None = None,
    old_dist: Distribution | None = None,
    dist: Distribution | None = None,
) -> Callable[[Tensor], Tensor]:
    """Returns v (P,) -> F v + damping·v at the policy's current parameters θ_old.

    F is the Hessian of the mean KL(π_old ‖ π_θ) at θ = θ_old, π_old being the policy's
    distribution on ``batch`` when this is called (it is the Fisher information there).

    ``config.fvp == "gauss_newton"``: F v = Jᵀ M J v (``algos.gauss_newton``), J the Jacobian
    of the distribution's tensors and M their Fisher information; the forward graph (``dist``,
    or one pass here) and the graph of u ↦ Jᵀ u are built once, and each call backpropagates
    twice through them.  The same matrix as double backprop at θ_old, in fewer passes.

    ``config.fvp == "autograd"``: double backprop, F v = ∇(∇KL · v).  The graph of ∇KL is built
    once and reused by every call; it stays valid only while the parameters are unchanged
    (autograd refuses a graph whose saved tensors were modified in place).

    ``config.fvp == "finite_difference"``: F v ≈ (∇KL(θ_old + εv) − ∇KL(θ_old)) / ε with π_old
    held fixed; ε = fd_epsilon · (1 + ‖θ_old‖) / ‖v‖, i.e. the probe lies at a distance relative
    to the parameters' size (a step of fixed absolute size drowns in float32 round-off).  Each call
    runs ``dist_fn`` once and leaves the parameters exactly at θ_old.

    ``old_dist`` (π_old on ``batch``, computed without grad) and ``dist`` (``dist_fn(policy,
    batch)`` at θ_old with its graph) may be handed in by a caller that has them already: the
    same values, one forward pass fewer each.
    """
    params = [p for p in policy.parameters() if p.requires_grad]
    damping = config.cg_damping
    if config.fvp == "gauss_newton":
        current = dist_fn(policy, batch) if dist is None else dist
        weights = mean_weights(current.batch_shape, mask, params[0].dtype)
        product = GaussNewtonProduct(current, params, weights)
        del current, dist

        def gauss_newton_fvp(v: Tensor) -> Tensor:
            Fv = torch.cat([t.reshape(-1) for t in product(_split(v, params))])
            return Fv + damping * v

        return gauss_newton_fvp

    if old_dist is None:
        with torch.no_grad():
            old_dist = dist_fn(policy, batch)

    def kl_grad(create_graph: bool, current: Distribution | None = None) -> Tensor:
        current = dist_fn(policy, batch) if current is None else current
        kl = _mean_kl(old_dist, current, mask)
        return flat_grad(kl, params, create_graph=create_graph)  # (P,)

    if config.fvp == "autograd":
        grad_kl = kl_grad(create_graph=True, current=dist)  # (P,), differentiable w.r.t. θ
        del dist

        def autograd_fvp(v: Tensor) -> Tensor:
            Fv = flat_grad(torch.dot(grad_kl, v.detach()), params, retain_graph=True)
            return Fv + damping * v

        return autograd_fvp

    theta_old = flat_params(params)  # (P,)
    scale = config.fd_epsilon * (1.0 + theta_old.norm().item())
    grad_kl_old = kl_grad(create_graph=False)  # (P,), ≈ 0: θ_old minimises the KL

    def finite_difference_fvp(v: Tensor) -> Tensor:
        v_norm = v.norm().item()
        if v_norm == 0.0:
            return torch.zeros_like(v)
        eps = scale / v_norm
        try:
            set_flat_params(params, theta_old + eps * v)
            grad_kl_probe = kl_grad(create_graph=False)
        finally:
            set_flat_params(params, theta_old)
        return (grad_kl_probe - grad_kl_old) / eps + damping * v

    return finite_difference_fvp


def _split(v: Tensor, params: Sequence[Tensor]) -> list[Tensor]:
    """A flat (P,) vector as views shaped like ``params``."""
    out, offset = [], 0
    for p in params:
        out.append(v[offset : offset + p.numel()].view_as(p))
        offset += p.numel()
    return out


# ---------------------------------------------------------------------------------------------
# The TRPO step.
# ---------------------------------------------------------------------------------------------


def _check_shapes(dist: Distribution, actions: Tensor, **tensors: Tensor | None) -> None:
    """Per-sample inputs must match the batch shape (broadcasting would silently mix rows)."""
    shape = dist.batch_shape
    with torch.no_grad():
        tensors = {"log_prob(actions)": dist.log_prob(actions), **tensors}
    for name, t in tensors.items():
        if t is not None and t.shape != shape:
            raise ValueError(
                f"trpo_step: {name} has shape {tuple(t.shape)}, expected the distribution's "
                f"batch shape {tuple(shape)}"
            )


def _evaluate(
    policy: nn.Module,
    dist_fn: DistFn,
    batch: Any,
    old_dist: Distribution,
    actions: Tensor,
    advantages: Tensor,
    old_log_probs: Tensor,
    mask: Tensor | None,
) -> tuple[float, float] | None:
    """(surrogate, mean KL) at the current parameters, or None where either is not finite.

    A ``ValueError`` counts as not finite: distributions validating their arguments raise it on
    NaN parameters.  ``dist_fn`` already ran at θ_old, so a bug in it cannot hide here.
    """
    with torch.no_grad():
        try:
            dist = dist_fn(policy, batch)
            surrogate = _surrogate(dist, actions, advantages, old_log_probs, mask).item()
            kl = _mean_kl(old_dist, dist, mask).item()
        except ValueError:
            return None
    if not (math.isfinite(surrogate) and math.isfinite(kl)):
        return None
    return surrogate, kl


def trpo_step(
    policy: nn.Module,
    dist_fn: DistFn,
    batch: Any,
    actions: Tensor,
    advantages: Tensor,
    old_log_probs: Tensor,
    config: TRPOStepConfig,
    mask: Tensor | None = None,
    subsample_fn: SubsampleFn | None = None,
    old_dist: Distribution | None = None,
) -> dict:
    """One TRPO update of ``policy``'s trainable parameters, in place.

    Args:
        policy: the module whose trainable parameters θ are updated.
        dist_fn: ``dist_fn(policy, batch)`` -> π_θ(·|o) with batch shape S, e.g. (N,) or (T, B).
        batch: whatever ``dist_fn`` needs (observations, previous actions, initial hidden state).
        actions: (*S, *event_shape) actions taken.
        advantages: (*S,) advantage estimates Â.
        old_log_probs: (*S,) log π_old(a) recorded when the actions were sampled.
        config: hyper-parameters (``TRPOStepConfig``).
        mask: optional (*S,) bool/float validity of each entry (padded recurrent batches).
        subsample_fn: ``subsample_fn(batch, fraction)`` returns the part of the batch used for
            Fisher-vector products when ``config.fvp_subsample < 1``; with a ``mask`` it returns
            ``(sub_batch, sub_mask)``.  Without it the whole batch is used.
        old_dist: ``dist_fn(policy, batch)`` at θ_old without grad, when the caller has it
            (it is computed here otherwise).

    One forward pass with grad serves both the policy gradient and, on the whole batch, the
    Fisher-vector products (their Gauss–Newton Jacobian, or the KL double backprop
    differentiates).  The stages are timed into
    ``madrl_fast.timing`` as ``update/policy_step/`` ``gradient``, ``fvp_cg`` and ``line_search``.

    Returns:
        Diagnostics (Python scalars): ``surrogate_before``, ``surrogate_after``, ``improvement``
        (after − before), ``expected_improvement`` (gᵀ·full step, the linear prediction),
        ``kl`` (mean KL between the old and the final policy), ``step_accepted``, ``backtracks``
        (shrinks before the accepted point; ``max_backtracks`` if none), ``grad_norm`` (‖g‖),
        ``step_norm`` (‖θ_new − θ_old‖) and ``status``: ``"accepted"``, ``"line_search_failed"``,
        ``"zero_gradient"``, ``"non_finite_surrogate"``, ``"non_finite_gradient"`` or
        ``"non_finite_step"``.  Except for ``"accepted"`` the parameters are left unchanged.
    """
    params = [p for p in policy.parameters() if p.requires_grad]
    if not params:
        raise ValueError("trpo_step: the policy has no trainable parameters")
    advantages = advantages.detach()
    old_log_probs = old_log_probs.detach()
    theta_old = flat_params(params)  # (P,)

    section = timing.section
    gradient = section("update/policy_step/gradient")
    gradient.__enter__()
    if old_dist is None:
        with torch.no_grad():
            old_dist = dist_fn(policy, batch)
    _check_shapes(old_dist, actions, advantages=advantages, old_log_probs=old_log_probs, mask=mask)

    # 1. Policy gradient g = ∇L(θ_old).  The forward pass's graph is kept for the products
    # below (when they use the whole batch, by Gauss–Newton or double backprop).
    subsampled = subsample_fn is not None and config.fvp_subsample < 1.0
    share = config.fvp in ("gauss_newton", "autograd") and not subsampled
    dist = dist_fn(policy, batch)
    surrogate = _surrogate(dist, actions, advantages, old_log_probs, mask)
    g = flat_grad(surrogate, params, retain_graph=share)  # (P,)
    if not share:
        del dist
        dist = None
    surrogate_before = surrogate.item()
    gradient.__exit__(None, None, None)
    grad_norm = g.norm().item()
    info: dict[str, Any] = {
        "surrogate_before": surrogate_before,
        "surrogate_after": surrogate_before,
        "improvement": 0.0,
        "expected_improvement": 0.0,
        "kl": 0.0,
        "step_accepted": False,
        "backtracks": 0,
        "grad_norm": grad_norm,
        "step_norm": 0.0,
    }
    if not math.isfinite(surrogate_before):
        return {**info, "status": "non_finite_surrogate"}
    if not math.isfinite(grad_norm):
        return {**info, "status": "non_finite_gradient"}
    if grad_norm == 0.0:
        return {**info, "status": "zero_gradient"}

    # 2. Natural-gradient direction s ≈ F⁻¹ g.  CG runs on the unit vector g/‖g‖ so that its
    # absolute tolerance means the same for any gradient size; β rescales the step anyway.
    cg = section("update/policy_step/fvp_cg")
    cg.__enter__()
    if subsampled:
        sub = subsample_fn(batch, config.fvp_subsample)
        fvp_batch, fvp_mask = sub if mask is not None else (sub, None)
        fvp = make_fisher_vector_product(policy, dist_fn, fvp_batch, config, fvp_mask)
    else:
        fvp = make_fisher_vector_product(policy, dist_fn, batch, config, mask, old_dist, dist)
    del dist
    # 3. Full step on the boundary of the quadratic trust region: ½ (βs)ᵀ F (βs) = Δ.  With
    # Gauss–Newton products (other round-off anyway) F s comes from CG's own products.
    if config.fvp == "gauss_newton":
        s, Fs = conjugate_gradient(fvp, g / grad_norm, config.cg_iters, with_product=True)
    else:
        s = conjugate_gradient(fvp, g / grad_norm, config.cg_iters)  # (P,)
        Fs = fvp(s)
    sFs = torch.dot(s, Fs).item()
    del fvp  # frees the products' graphs before the line search
    cg.__exit__(None, None, None)
    if not (math.isfinite(sFs) and sFs > 0.0):
        return {**info, "status": "non_finite_step"}
    full_step = math.sqrt(2.0 * config.max_kl / sFs) * s  # (P,)
    expected_improvement = torch.dot(g, full_step).item()
    if not (torch.isfinite(full_step).all() and math.isfinite(expected_improvement)):
        return {**info, "status": "non_finite_step"}
    info["expected_improvement"] = expected_improvement

    # 4. Backtracking line search from the full step.
    with section("update/policy_step/line_search"):
        return _line_search(
            policy,
            dist_fn,
            batch,
            old_dist,
            actions,
            advantages,
            old_log_probs,
            mask,
            config,
            params,
            theta_old,
            full_step,
            surrogate_before,
            info,
        )


def _line_search(
    policy: nn.Module,
    dist_fn: DistFn,
    batch: Any,
    old_dist: Distribution,
    actions: Tensor,
    advantages: Tensor,
    old_log_probs: Tensor,
    mask: Tensor | None,
    config: TRPOStepConfig,
    params: list[Tensor],
    theta_old: Tensor,
    full_step: Tensor,
    surrogate_before: float,
    info: dict[str, Any],
) -> dict:
    """``trpo_step``'s step 4: the first of the shrinking steps that improves the surrogate
    within the trust region, or θ_old restored."""
    for backtracks in range(config.max_backtracks + 1):
        step = config.backtrack_ratio**backtracks * full_step
        set_flat_params(params, theta_old + step)
        candidate = _evaluate(
            policy, dist_fn, batch, old_dist, actions, advantages, old_log_probs, mask
        )
        if candidate is None:
            continue
        surrogate_after, kl = candidate
        if surrogate_after > surrogate_before and kl <= config.max_kl:
            return {
                **info,
                "surrogate_after": surrogate_after,
                "improvement": surrogate_after - surrogate_before,
                "kl": kl,
                "step_accepted": True,
                "backtracks": backtracks,
                "step_norm": step.norm().item(),
                "status": "accepted",
            }
    set_flat_params(params, theta_old)
    return {**info, "backtracks": config.max_backtracks, "status": "line_search_failed"}


# ---------------------------------------------------------------------------------------------
# Grouped TRPO: independent updates of G policies held as one batched module (concurrent scheme).
# ---------------------------------------------------------------------------------------------


def _group_flat(tensors: Sequence[Tensor], groups: int) -> Tensor:
    """Per-parameter tensors with a leading group axis -> one (G, P_g) matrix."""
    return torch.cat([t.reshape(groups, -1) for t in tensors], dim=1)


def _group_unflat(flat: Tensor, params: Sequence[Tensor]) -> list[Tensor]:
    """Inverse of ``_group_flat`` for the shapes of ``params``."""
    out, offset = [], 0
    for p in params:
        n = p[0].numel()
        out.append(flat[:, offset : offset + n].reshape(p.shape))
        offset += n
    return out


def _group_means(x: Tensor, mask: Tensor | None) -> Tensor:
    """Means of ``x[..., G]`` over every axis but the last (the group axis), masked; (G,)."""
    x = x.reshape(-1, x.shape[-1])
    if mask is None:
        return x.mean(dim=0)
    m = mask.reshape(-1, x.shape[-1]).to(x.dtype)
    return (x * m).sum(dim=0) / m.sum(dim=0).clamp_min(torch.finfo(x.dtype).tiny)


def _group_grad(
    output: Tensor,
    params: Sequence[Tensor],
    create_graph: bool = False,
    retain_graph: bool = False,
) -> Tensor:
    """∇ output as (G, P_g); ``output`` is a sum of per-group terms, so row j is group j's."""
    grads = torch.autograd.grad(
        output,
        params,
        create_graph=create_graph,
        retain_graph=retain_graph or create_graph,
        allow_unused=True,
    )
    groups = params[0].shape[0]
    return _group_flat(
        [torch.zeros_like(p) if g is None else g for p, g in zip(params, grads, strict=True)],
        groups,
    )


def _grouped_fd_fvp(
    kl_sum_fn: Callable[[], Tensor], params: Sequence[Tensor], config: TRPOStepConfig
) -> Callable[[Tensor], Tensor]:
    """Finite-difference products per group, (∇KL_j(θ_j + ε_j v_j) − ∇KL_j(θ_j)) / ε_j, with
    ε_j relative to ‖θ_j‖ as in ``make_fisher_vector_product``; all groups probed at once."""
    groups = params[0].shape[0]
    theta_old = _group_flat([p.detach() for p in params], groups).clone()
    scale = config.fd_epsilon * (1.0 + theta_old.norm(dim=1))  # (G,)
    grad_old = _group_grad(kl_sum_fn(), params)

    def set_params(flat: Tensor) -> None:
        with torch.no_grad():
            for p, value in zip(params, _group_unflat(flat, params), strict=True):
                p.copy_(value)

    def fvp(v: Tensor) -> Tensor:
        norm = v.norm(dim=1)
        eps = torch.where(norm > 0, scale / torch.where(norm > 0, norm, 1.0), 0.0)[:, None]
        try:
            set_params(theta_old + eps * v)
            grad_probe = _group_grad(kl_sum_fn(), params)
        finally:
            set_params(theta_old)
        safe = torch.where(eps > 0, eps, 1.0)
        return torch.where(eps > 0, (grad_probe - grad_old) / safe, 0.0) + config.cg_damping * v

    return fvp


def _grouped_fvp(
    kl_sum: Tensor, params: Sequence[Tensor], damping: float
) -> Callable[[Tensor], Tensor]:
    """v (G, P_g) -> F_j v_j + damping v_j per row, from the summed per-group KL.

    The groups share no parameters, so the Hessian of the summed KL is block-diagonal and one
    double-backprop pass yields every block's product.  The graph of ∇KL is built once and
    reused, valid while the parameters are unchanged.
    """
    grad_kl = _group_grad(kl_sum, params, create_graph=True)  # (G, P_g)
    groups = params[0].shape[0]

    def fvp(v: Tensor) -> Tensor:
        grads = torch.autograd.grad(
            (grad_kl * v.detach()).sum(), params, retain_graph=True, allow_unused=True
        )
        zeros = [
            torch.zeros_like(p) if gr is None else gr for p, gr in zip(params, grads, strict=True)
        ]
        return _group_flat(zeros, groups) + damping * v

    return fvp


def _grouped_gauss_newton_fvp(
    product: GaussNewtonProduct, params: Sequence[Tensor], damping: float
) -> Callable[[Tensor], Tensor]:
    """v (G, P_g) -> F_j v_j + damping v_j per row by Gauss–Newton: with weights that make the
    KL the sum of the per-group means, Jᵀ M J is block-diagonal over the groups (no group's
    output depends on another's weights), so one product serves every group."""
    groups = params[0].shape[0]

    def fvp(v: Tensor) -> Tensor:
        return _group_flat(product(_group_unflat(v, params)), groups) + damping * v

    return fvp


def grouped_conjugate_gradient(
    Avp: Callable[[Tensor], Tensor],
    b: Tensor,
    iters: int,
    tol: float = 1e-10,
    with_product: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """``conjugate_gradient`` run independently on each row of ``b`` (G, P) for a block-diagonal A.

    ``Avp`` maps (G, P) -> (G, P), row j being A_j v_j.  Each row has its own step sizes, and a
    row stops (keeps its x) once its residual is below ``tol`` or its curvature is not positive.
    ``with_product``: also return A x from CG's own products, as ``conjugate_gradient``.
    """
    x = torch.zeros_like(b)
    Ax = torch.zeros_like(b) if with_product else None
    r, p = b.clone(), b.clone()
    rr = (r * r).sum(dim=1)  # (G,)
    active = torch.ones(len(b), dtype=torch.bool, device=b.device)
    for _ in range(iters):
        active = active & (rr >= tol)
        if not active.any():
            break
        Ap = Avp(p)
        curvature = (p * Ap).sum(dim=1)
        active = active & (curvature > 0)
        alpha = torch.where(active, rr / torch.where(active, curvature, 1.0), 0.0)[:, None]
        x = x + alpha * p
        if Ax is not None:
            Ax = Ax + alpha * Ap
        r = r - alpha * Ap
        rr_next = (r * r).sum(dim=1)
        beta = torch.where(active, rr_next / torch.where(active, rr, 1.0), 0.0)[:, None]
        p = torch.where(active[:, None], r + beta * p, p)
        rr = torch.where(active, rr_next, rr)
    return (x, Ax) if Ax is not None else x


def grouped_trpo_step(
    policy: nn.Module,
    dist_fn: DistFn,
    batch: Any,
    actions: Tensor,
    advantages: Tensor,
    old_log_probs: Tensor,
    config: TRPOStepConfig,
    mask: Tensor | None = None,
) -> dict:
    """G independent TRPO updates at once, one per group of parameters (concurrent learners).

    Every trainable parameter of ``policy`` has a leading group axis G (policy j's weights are
    ``p[j]``), and ``dist_fn(policy, batch)`` returns a distribution whose batch shape ends with
    G, group j's entries depending on ``p[j]`` only.  Because the groups share no parameters the
    Fisher matrix is block-diagonal, so one product of the summed KL's Hessian (Gauss–Newton,
    on the gradient's forward pass, or double backprop) yields every block's Fisher-vector
    product; conjugate gradient, the KL-boundary scaling and the backtracking line
    search then run per group (each group accepts the first of its points that improves its own
    surrogate within its own KL bound).  The result equals G separate ``trpo_step`` calls.

    Args: as ``trpo_step``; ``advantages``, ``old_log_probs`` and ``mask`` have shape (*S, G).

    Returns:
        Per-group lists ``kl``, ``improvement``, ``backtracks``, ``step_accepted``, ``status``
        (``"accepted"`` or ``"line_search_failed"``, else a reason as in ``trpo_step``), plus
        ``kl_mean``, ``kl_max``, ``improvement_mean`` and ``accepted`` (how many groups moved).
    """
    params = [p for p in policy.parameters() if p.requires_grad]
    if not params:
        raise ValueError("grouped_trpo_step: the policy has no trainable parameters")
    groups = params[0].shape[0]
    if any(p.dim() == 0 or p.shape[0] != groups for p in params):
        raise ValueError("grouped_trpo_step: every parameter needs the same leading group axis")
    advantages, old_log_probs = advantages.detach(), old_log_probs.detach()
    theta_old = _group_flat([p.detach() for p in params], groups).clone()  # (G, P_g)

    def set_params(flat: Tensor) -> None:
        with torch.no_grad():
            for p, value in zip(params, _group_unflat(flat, params), strict=True):
                p.copy_(value)

    with torch.no_grad():
        old_dist = dist_fn(policy, batch)
    _check_shapes(old_dist, actions, advantages=advantages, old_log_probs=old_log_probs, mask=mask)
    if old_dist.batch_shape[-1] != groups:
        raise ValueError(
            f"grouped_trpo_step: the batch shape {tuple(old_dist.batch_shape)} must end with the "
            f"{groups} groups"
        )

    def surrogates(dist: Distribution) -> Tensor:  # (G,)
        ratio = torch.exp(dist.log_prob(actions) - old_log_probs)
        return _group_means(ratio * advantages, mask)

    def kls(dist: Distribution) -> Tensor:  # (G,)
        return _group_means(kl_divergence(old_dist, dist), mask)

    # One forward pass with grad serves the gradient and the Gauss–Newton products.
    gauss_newton = config.fvp == "gauss_newton"
    dist = dist_fn(policy, batch)
    surrogate = surrogates(dist)
    g = _group_grad(surrogate.sum(), params, retain_graph=gauss_newton)  # (G, P_g)
    before = surrogate.detach()
    before_list = before.tolist()
    grad_norm = g.norm(dim=1)  # (G,)
    status = ["pending"] * groups
    for j in range(groups):
        if not math.isfinite(before_list[j]):
            status[j] = "non_finite_surrogate"
        elif not math.isfinite(grad_norm[j].item()):
            status[j] = "non_finite_gradient"
        elif grad_norm[j].item() == 0.0:
            status[j] = "zero_gradient"
    live = torch.tensor([s == "pending" for s in status])
    g = torch.where(live[:, None], g, 0.0)

    if gauss_newton:
        weights = group_mean_weights(dist.batch_shape, mask, theta_old.dtype)
        product = GaussNewtonProduct(dist, params, weights)
        fvp = _grouped_gauss_newton_fvp(product, params, config.cg_damping)
        del product
    elif config.fvp == "autograd":
        fvp = _grouped_fvp(kls(dist_fn(policy, batch)).sum(), params, config.cg_damping)
    else:
        fvp = _grouped_fd_fvp(lambda: kls(dist_fn(policy, batch)).sum(), params, config)
    del dist
    unit = g / torch.where(live, grad_norm, 1.0)[:, None]
    if gauss_newton:  # F s from CG's own products, as in trpo_step
        s, Fs = grouped_conjugate_gradient(fvp, unit, config.cg_iters, with_product=True)
    else:
        s = grouped_conjugate_gradient(fvp, unit, config.cg_iters)  # (G, P_g)
        Fs = fvp(s)
    sFs = (s * Fs).sum(dim=1)
    del fvp  # frees the products' graphs before the line search
    for j in range(groups):
        if status[j] == "pending" and not (math.isfinite(sFs[j].item()) and sFs[j].item() > 0):
            status[j] = "non_finite_step"
    live = torch.tensor([st == "pending" for st in status])
    scale = torch.where(live, torch.sqrt(2.0 * config.max_kl / torch.where(live, sFs, 1.0)), 0.0)
    full_step = scale[:, None] * s  # (G, P_g)

    # Line search: every pending group tries its next shorter point each round.
    accepted_step = torch.zeros_like(full_step)
    kl_final = torch.zeros(groups, dtype=theta_old.dtype)
    after = before.clone()
    backtracks = [0] * groups
    for k in range(config.max_backtracks + 1):
        pending = torch.tensor([st == "pending" for st in status])
        if not pending.any():
            break
        trial = torch.where(pending[:, None], config.backtrack_ratio**k * full_step, accepted_step)
        set_params(theta_old + trial)
        with torch.no_grad():
            try:
                dist = dist_fn(policy, batch)
                cand_surr, cand_kl = surrogates(dist), kls(dist)
            except ValueError:
                continue
        for j in torch.nonzero(pending).flatten().tolist():
            sj, kj = cand_surr[j].item(), cand_kl[j].item()
            ok = math.isfinite(sj) and math.isfinite(kj)
            if ok and sj > before_list[j] and kj <= config.max_kl:
                status[j], backtracks[j] = "accepted", k
                accepted_step[j], kl_final[j], after[j] = trial[j], kj, sj
    for j, st in enumerate(status):
        if st == "pending":
            status[j], backtracks[j] = "line_search_failed", config.max_backtracks
    set_params(theta_old + accepted_step)
    kl_list = kl_final.tolist()
    improvement = (after - before).tolist()
    return {
        "kl": kl_list,
        "improvement": improvement,
        "backtracks": backtracks,
        "step_accepted": [st == "accepted" for st in status],
        "status": status,
        "kl_mean": float(sum(kl_list) / groups),
        "kl_max": float(max(kl_list)),
        "improvement_mean": float(sum(improvement) / groups),
        "accepted": sum(st == "accepted" for st in status),
    }
