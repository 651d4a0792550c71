"""Trust region policy optimisation: the update core of PS-TRPO (spec 5.4, paper Algorithm 1).

One call of ``trpo_step`` maximises the surrogate

    L(θ) = mean_i [ π_θ(a_i | o_i) / π_old(a_i | o_i) · Â_i ]

subject to the trust region  mean_i KL(π_old(·|o_i) ‖ π_θ(·|o_i)) ≤ Δ:

1. g = ∇L(θ_old), the policy gradient;
2. s ≈ F⁻¹ g by conjugate gradient, where F (the Fisher information, i.e. the Hessian of the mean
   KL at θ_old) is only touched through Fisher-vector products F·v;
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

DistFn = Callable[[nn.Module, Any], Distribution]
SubsampleFn = Callable[[Any, float], Any]


@dataclass
class TRPOConfig:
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
    fvp: Literal["autograd", "finite_difference"] = "autograd"
    """Fisher-vector product by double backprop, or by finite differences of the KL gradient."""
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
            "fvp": self.fvp in ("autograd", "finite_difference"),
            "fd_epsilon": self.fd_epsilon > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"TRPOConfig.{name}: invalid value {getattr(self, name)!r}")


# ---------------------------------------------------------------------------------------------
# Flat parameter vectors.  TRPO works in the space of all trainable parameters concatenated in
# ``policy.parameters()`` order; these helpers convert between that vector (P,) and the tensors.
# ---------------------------------------------------------------------------------------------


def _flat_params(params: Sequence[Tensor]) -> Tensor:
    """Copy of the parameters as one vector (P,)."""
    return torch.cat([p.detach().reshape(-1) for p in params]).clone()


def _set_flat_params(params: Sequence[Tensor], flat: Tensor) -> None:
    """Writes the vector ``flat`` (P,) into the parameters, in place."""
    offset = 0
    with torch.no_grad():
        for p in params:
            n = p.numel()
            p.copy_(flat[offset : offset + n].view_as(p))
            offset += n


def _flat_grad(
    output: Tensor,
    params: Sequence[Tensor],
    create_graph: bool = False,
    retain_graph: bool | None = None,
) -> Tensor:
    """∇ output w.r.t. the parameters as one vector (P,); parameters it ignores get zeros.

    ``retain_graph`` defaults to ``create_graph``, as in ``torch.autograd.grad``: a gradient that
    is itself differentiated later needs the forward graph kept.
    """
    grads = torch.autograd.grad(
        output, params, create_graph=create_graph, retain_graph=retain_graph, allow_unused=True
    )
    return torch.cat(
        [
            (torch.zeros_like(p) if g is None else g).reshape(-1)
            for p, g in zip(params, grads, strict=True)
        ]
    )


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
    Avp: Callable[[Tensor], Tensor], b: Tensor, iters: int, tol: float = 1e-10
) -> Tensor:
    """Approximately solves A x = b for a symmetric positive-definite A known only through A·v.

    Args:
        Avp: the matrix-vector product v (P,) -> A v (P,).
        b: right-hand side (P,).
        iters: most iterations (= calls of ``Avp``); exact after P iterations in exact arithmetic.
        tol: stop once the squared residual ‖b − A x‖² falls below this.

    Returns:
        x (P,), starting from x = 0.  Stops early if the curvature pᵀAp along a search direction
        is not positive (A not positive-definite there, e.g. through round-off).
    """
    x = torch.zeros_like(b)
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
        r = r - alpha * Ap
        rr_next = torch.dot(r, r)
        p = r + (rr_next / rr) * p
        rr = rr_next
    return x


# ---------------------------------------------------------------------------------------------
# Fisher-vector product.
# ---------------------------------------------------------------------------------------------


def make_fisher_vector_product(
    policy: nn.Module,
    dist_fn: DistFn,
    batch: Any,
    config: TRPOConfig,
    mask: Tensor | None = None,
) -> Callable[[Tensor], Tensor]:
    """Returns v (P,) -> F v + damping·v at the policy's current parameters θ_old.

    F is the Hessian of the mean KL(π_old ‖ π_θ) at θ = θ_old, π_old being the policy's
    distribution on ``batch`` when this is called (it is the Fisher information there).

    ``config.fvp == "autograd"``: double backprop, F v = ∇(∇KL · v).  The graph of ∇KL is built
    once and reused by every call; it stays valid only while the parameters are unchanged
    (autograd refuses a graph whose saved tensors were modified in place).

    ``config.fvp == "finite_difference"``: F v ≈ (∇KL(θ_old + εv) − ∇KL(θ_old)) / ε with π_old
    held fixed; ε = fd_epsilon · (1 + ‖θ_old‖) / ‖v‖, i.e. the probe lies at a distance relative
    to the parameters' size (a step of fixed absolute size drowns in float32 round-off).  Each call
    runs ``dist_fn`` once and leaves the parameters exactly at θ_old.
    """
    params = [p for p in policy.parameters() if p.requires_grad]
    damping = config.cg_damping
    with torch.no_grad():
        old_dist = dist_fn(policy, batch)

    def kl_grad(create_graph: bool) -> Tensor:
        kl = _mean_kl(old_dist, dist_fn(policy, batch), mask)
        return _flat_grad(kl, params, create_graph=create_graph)  # (P,)

    if config.fvp == "autograd":
        grad_kl = kl_grad(create_graph=True)  # (P,), differentiable w.r.t. θ

        def autograd_fvp(v: Tensor) -> Tensor:
            Fv = _flat_grad(torch.dot(grad_kl, v.detach()), params, retain_graph=True)
            return Fv + damping * v

        return autograd_fvp

    theta_old = _flat_params(params)  # (P,)
    scale = config.fd_epsilon * (1.0 + theta_old.norm().item())
    grad_kl_old = kl_grad(create_graph=False)  # (P,), ≈ 0: θ_old minimises the KL

    def finite_difference_fvp(v: Tensor) -> Tensor:
        v_norm = v.norm().item()
        if v_norm == 0.0:
            return torch.zeros_like(v)
        eps = scale / v_norm
        try:
            _set_flat_params(params, theta_old + eps * v)
            grad_kl_probe = kl_grad(create_graph=False)
        finally:
            _set_flat_params(params, theta_old)
        return (grad_kl_probe - grad_kl_old) / eps + damping * v

    return finite_difference_fvp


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
    config: TRPOConfig,
    mask: Tensor | None = None,
    subsample_fn: SubsampleFn | None = None,
) -> dict:
    """One TRPO update of ``policy``'s trainable parameters, in place.

    Args:
        policy: the module whose trainable parameters θ are updated.
        dist_fn: ``dist_fn(policy, batch)`` -> π_θ(·|o) with batch shape S, e.g. (N,) or (T, B).
        batch: whatever ``dist_fn`` needs (observations, previous actions, initial hidden state).
        actions: (*S, *event_shape) actions taken.
        advantages: (*S,) advantage estimates Â.
        old_log_probs: (*S,) log π_old(a) recorded when the actions were sampled.
        config: hyper-parameters (``TRPOConfig``).
        mask: optional (*S,) bool/float validity of each entry (padded recurrent batches).
        subsample_fn: ``subsample_fn(batch, fraction)`` returns the part of the batch used for
            Fisher-vector products when ``config.fvp_subsample < 1``; with a ``mask`` it returns
            ``(sub_batch, sub_mask)``.  Without it the whole batch is used.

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
    theta_old = _flat_params(params)  # (P,)

    with torch.no_grad():
        old_dist = dist_fn(policy, batch)
    _check_shapes(old_dist, actions, advantages=advantages, old_log_probs=old_log_probs, mask=mask)

    # 1. Policy gradient g = ∇L(θ_old).
    surrogate = _surrogate(dist_fn(policy, batch), actions, advantages, old_log_probs, mask)
    g = _flat_grad(surrogate, params)  # (P,)
    surrogate_before = surrogate.item()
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
    fvp_batch, fvp_mask = batch, mask
    if subsample_fn is not None and config.fvp_subsample < 1.0:
        sub = subsample_fn(batch, config.fvp_subsample)
        fvp_batch, fvp_mask = sub if mask is not None else (sub, None)
    fvp = make_fisher_vector_product(policy, dist_fn, fvp_batch, config, fvp_mask)
    s = conjugate_gradient(fvp, g / grad_norm, config.cg_iters)  # (P,)

    # 3. Full step on the boundary of the quadratic trust region: ½ (βs)ᵀ F (βs) = Δ.
    sFs = torch.dot(s, fvp(s)).item()
    del fvp  # frees the double-backprop graph before the line search
    if not (math.isfinite(sFs) and sFs > 0.0):
        return {**info, "status": "non_finite_step"}
    full_step = math.sqrt(2.0 * config.max_kl / sFs) * s  # (P,)
    expected_improvement = torch.dot(g, full_step).item()
    if not (torch.isfinite(full_step).all() and math.isfinite(expected_improvement)):
        return {**info, "status": "non_finite_step"}
    info["expected_improvement"] = expected_improvement

    # 4. Backtracking line search from the full step.
    for backtracks in range(config.max_backtracks + 1):
        step = config.backtrack_ratio**backtracks * full_step
        _set_flat_params(params, theta_old + step)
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
    _set_flat_params(params, theta_old)
    return {**info, "backtracks": config.max_backtracks, "status": "line_search_failed"}
