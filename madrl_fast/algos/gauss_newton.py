"""The Fisher-vector product in Gauss–Newton form, F v = Jᵀ M J v (TRPO's conjugate gradient).

Let z(θ) be the tensors the policy's distribution is built from (the logits of a
``Categorical``; the mean and the standard deviation of a diagonal ``Normal``), J = ∂z/∂θ, and
KL(θ) = Σ_i w_i KL(π_old(·|o_i) ‖ π_θ(·|o_i)) the (masked) mean KL with weights w_i.  By the
chain rule

    ∇²_θ KL = Jᵀ (∇²_z KL) J + Σ_k (∂KL/∂z_k) ∇²_θ z_k,

and at θ = θ_old the KL is at its minimum over z, so ∂KL/∂z = 0 and the second term vanishes:
the Hessian the TRPO step needs is exactly Jᵀ M J with M = ∇²_z KL at z_old, the Fisher
information of the distribution in z, block-diagonal over rows:

=======================  =========================================================================
categorical, logits z    M_i = w_i (diag(p_i) − p_i p_iᵀ)   (softmax Jacobian; invariant to the
                         normalisation of the logits, as (diag(p) − p pᵀ) 1 = 0)
diagonal Gaussian        M_i = w_i / σ² on each mean, w_i · 2 / σ² on each σ, no cross terms
                         (∂²/∂σ² of log σ/σ₀ + (σ₀² + (μ−μ₀)²) / 2σ² is 2/σ² at σ = σ₀;
                         in log σ that is the familiar 2)
=======================  =========================================================================

``GaussNewtonProduct`` keeps the graph of one forward pass with grad (which the policy gradient
already made) and, once, the graph of the linear map u ↦ Jᵀ u (one backward with
``create_graph``).  Each product is then two passes over graphs that already exist: J v as the
gradient of (Jᵀ u)·v with respect to u, and Jᵀ (M J v) as an ordinary backward through the
forward graph.  Double backprop of the KL differentiates the network's second derivatives too
(they are multiplied by ∂KL/∂z = 0) and so costs more per product; in exact arithmetic the two
are the same matrix.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torch.distributions import Categorical, Distribution, Independent, Normal


def _base(dist: Distribution) -> tuple[Distribution, int]:
    """The distribution under any ``Independent`` wrappers, and how many batch axes they
    reinterpret as event axes."""
    extra = 0
    while isinstance(dist, Independent):
        extra += dist.reinterpreted_batch_ndims
        dist = dist.base_dist
    if not isinstance(dist, Categorical | Normal):
        raise TypeError(
            f"the Gauss–Newton Fisher-vector product supports Categorical and diagonal Normal "
            f"policies, got {type(dist).__name__}; use fvp='autograd'"
        )
    return dist, extra


def mean_weights(shape: torch.Size, mask: Tensor | None, dtype: torch.dtype) -> Tensor:
    """w with Σ w_i x_i = the (masked) mean of x over ``shape`` (``trpo_step._masked_mean``)."""
    if mask is None:
        return torch.full(shape, 1.0 / max(shape.numel(), 1), dtype=dtype)
    m = mask.to(dtype)
    return m / m.sum().clamp_min(torch.finfo(dtype).tiny)


def group_mean_weights(shape: torch.Size, mask: Tensor | None, dtype: torch.dtype) -> Tensor:
    """w for the per-group means over every axis but the last (``trpo_step._group_means``)."""
    groups = shape[-1]
    if mask is None:
        return torch.full(shape, groups / max(shape.numel(), 1), dtype=dtype)
    m = mask.to(dtype)
    totals = m.reshape(-1, groups).sum(dim=0)
    return m / totals.clamp_min(torch.finfo(dtype).tiny)


class GaussNewtonProduct:
    """v ↦ Jᵀ M J v at the parameters ``dist`` was computed at (see the module docstring).

    Args:
        dist: the policy's distribution on the batch, computed with grad (its graph is kept
            until this object is dropped); ``Categorical`` or ``Normal``, possibly under
            ``Independent``.
        params: the parameters θ (the product's vectors come as one tensor per parameter).
        weights: the mean's weight of every entry, shape ``dist.batch_shape``
            (``mean_weights``, ``group_mean_weights``).

    Valid while the parameters are unchanged (autograd refuses a graph whose saved tensors
    were modified in place).
    """

    def __init__(self, dist: Distribution, params: Sequence[Tensor], weights: Tensor) -> None:
        if tuple(weights.shape) != tuple(dist.batch_shape):
            raise ValueError(
                f"GaussNewtonProduct: weights have shape {tuple(weights.shape)}, expected the "
                f"distribution's batch shape {tuple(dist.batch_shape)}"
            )
        base, extra = _base(dist)
        self._params = list(params)
        w = weights.detach().reshape(*weights.shape, *(1,) * extra)  # broadcasts on base's axes
        if isinstance(base, Categorical):
            self._probs = base.probs.detach()
            outputs = [base.logits]
            curvature = [w[..., None] * self._probs]  # w p, broadcast over the logits axis
        else:
            inverse_var = base.scale.detach().pow(-2)
            outputs = [base.loc, base.scale]
            curvature = [w * inverse_var, 2.0 * w * inverse_var]
        keep = [i for i, z in enumerate(outputs) if z.requires_grad]
        self._categorical = isinstance(base, Categorical)
        self._outputs = [outputs[i] for i in keep]
        self._curvature = [curvature[i] for i in keep]
        # The linear map u -> Jᵀ u with its own graph: differentiating it in u gives J v.
        self._dummies = [torch.zeros_like(z, requires_grad=True) for z in self._outputs]
        jt_u = torch.autograd.grad(
            self._outputs,
            self._params,
            grad_outputs=self._dummies,
            create_graph=True,
            allow_unused=True,
        )
        self._used = [i for i, g in enumerate(jt_u) if g is not None and g.requires_grad]
        self._jt_u = [jt_u[i] for i in self._used]

    def jvp(self, vectors: Sequence[Tensor]) -> list[Tensor]:
        """J v: one tensor per output, shaped like it."""
        if not self._jt_u:
            return [torch.zeros_like(z) for z in self._outputs]
        jv = torch.autograd.grad(
            self._jt_u,
            self._dummies,
            grad_outputs=[vectors[i].detach() for i in self._used],
            retain_graph=True,
            allow_unused=True,
        )
        return [
            torch.zeros_like(z) if t is None else t for z, t in zip(self._outputs, jv, strict=True)
        ]

    def curvature(self, jv: Sequence[Tensor]) -> list[Tensor]:
        """M (J v), per output."""
        if self._categorical:
            (u,) = jv
            (c,) = self._curvature
            return [c * u - c * (self._probs * u).sum(dim=-1, keepdim=True)]
        return [c * u for c, u in zip(self._curvature, jv, strict=True)]

    def __call__(self, vectors: Sequence[Tensor]) -> list[Tensor]:
        """Jᵀ M J v for v given as one tensor per parameter; the result likewise."""
        mjv = self.curvature(self.jvp(vectors))
        grads = torch.autograd.grad(
            self._outputs, self._params, grad_outputs=mjv, retain_graph=True, allow_unused=True
        )
        return [
            torch.zeros_like(p) if g is None else g
            for p, g in zip(self._params, grads, strict=True)
        ]
