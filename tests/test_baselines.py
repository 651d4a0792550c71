"""Value baselines: the linear feature baseline against closed-form least squares, and the MLP."""

from __future__ import annotations

import numpy as np
import pytest

from madrl_fast import baselines
from madrl_fast.baselines import LinearFeatureBaseline, MLPValueBaseline


def random_batch(rng: np.random.Generator, n: int = 300, shape: tuple[int, ...] = (2, 2)):
    obs = rng.normal(scale=4.0, size=(n, *shape))  # some entries beyond the +-10 clip
    obs[0, 0, 0] = 25.0
    t = rng.integers(0, 200, size=n)
    returns = rng.normal(size=n) + obs.reshape(n, -1)[:, 0] + 0.02 * t
    return obs, t, returns


def test_features_by_hand() -> None:
    obs = np.array([[1.0, -12.0], [3.0, 0.5]])
    x = LinearFeatureBaseline.features(obs, np.array([0, 50]))
    want = [
        [1.0, -10.0, 1.0, 100.0, 0.0, 0.0, 0.0, 1.0],
        [3.0, 0.5, 9.0, 0.25, 0.5, 0.25, 0.125, 1.0],
    ]
    np.testing.assert_allclose(x, want)
    assert x.dtype == np.float64


def test_linear_baseline_predicts_zero_before_fit() -> None:
    b = LinearFeatureBaseline()
    v = b.predict(np.ones((5, 3)), np.arange(5))
    assert v.shape == (5,) and v.dtype == np.float32 and not v.any()


def test_linear_baseline_matches_least_squares() -> None:
    rng = np.random.default_rng(0)
    obs, t, returns = random_batch(rng)
    b = LinearFeatureBaseline(reg_coeff=1e-10)
    mse = b.fit(obs, t, returns)
    x = LinearFeatureBaseline.features(obs, t)
    w, *_ = np.linalg.lstsq(x, returns, rcond=None)
    np.testing.assert_allclose(b.coeffs, w, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(b.predict(obs, t), x @ w, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(mse, np.mean((x @ w - returns) ** 2), rtol=1e-6)
    assert b.reg_used == 1e-10
    # New rows: prediction is the fitted linear function of their features.
    obs2, t2, _ = random_batch(rng, 7)
    x2 = LinearFeatureBaseline.features(obs2, t2)
    np.testing.assert_allclose(b.predict(obs2, t2), x2 @ w, rtol=1e-5, atol=1e-5)


def test_linear_baseline_ridge_shrinks_with_large_reg() -> None:
    rng = np.random.default_rng(1)
    obs, t, returns = random_batch(rng)
    x = LinearFeatureBaseline.features(obs, t)
    b = LinearFeatureBaseline(reg_coeff=50.0)
    b.fit(obs, t, returns)
    want = np.linalg.solve(x.T @ x + 50.0 * np.eye(x.shape[1]), x.T @ returns)
    np.testing.assert_allclose(b.coeffs, want, rtol=1e-8)


def test_linear_baseline_escalates_reg_after_nan(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(2)
    obs, t, returns = random_batch(rng)
    regs: list[float] = []
    solve = baselines._ridge_solve

    def flaky(lhs: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        regs.append(float(lhs[-1, -1] - len(obs)))  # the constant feature's Gram entry is N
        if len(regs) < 3:
            return np.full_like(rhs, np.nan if len(regs) == 1 else np.inf)
        return solve(lhs, rhs)

    monkeypatch.setattr(baselines, "_ridge_solve", flaky)
    b = LinearFeatureBaseline(reg_coeff=1e-5)
    b.fit(obs, t, returns)
    np.testing.assert_allclose(regs, [1e-5, 1e-4, 1e-3], rtol=1e-6)
    assert b.reg_used == pytest.approx(1e-3)
    assert np.isfinite(b.coeffs).all() and np.isfinite(b.predict(obs, t)).all()


def test_linear_baseline_keeps_previous_fit_when_every_attempt_fails(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rng = np.random.default_rng(3)
    obs, t, returns = random_batch(rng)
    b = LinearFeatureBaseline()
    b.fit(obs, t, returns)
    before = b.coeffs.copy()
    calls = []

    def broken(lhs: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        calls.append(1)
        if len(calls) == 1:
            raise np.linalg.LinAlgError("singular")
        return np.full_like(rhs, np.nan)

    monkeypatch.setattr(baselines, "_ridge_solve", broken)
    with pytest.warns(RuntimeWarning, match="keeping the previous"):
        b.fit(obs, t, returns + 5.0)
    assert len(calls) == 5
    np.testing.assert_array_equal(b.coeffs, before)


def test_linear_baseline_checks_shapes() -> None:
    b = LinearFeatureBaseline()
    with pytest.raises(ValueError, match="t must"):
        b.fit(np.zeros((4, 2)), np.zeros(3), np.zeros(4))
    b.fit(np.zeros((4, 2)), np.zeros(4), np.zeros(4))
    with pytest.raises(ValueError, match="fitted on 2"):
        b.predict(np.zeros((4, 3)), np.zeros(4))


def test_mlp_baseline_reduces_mse_on_learnable_target() -> None:
    rng = np.random.default_rng(0)
    n, d = 2000, 4
    obs = rng.uniform(-1.0, 1.0, size=(n, d)).astype(np.float32)
    target = 3.0 * np.sin(2.0 * obs[:, 0]) + 2.0 * obs[:, 1] * obs[:, 2] + 5.0
    b = MLPValueBaseline(d, hidden=(32, 32), lr=3e-3, epochs=10, minibatch=64, seed=0)
    assert not b.predict(obs).any()  # 0 before the first fit
    first = b.fit(obs, None, target)
    for _ in range(3):
        last = b.fit(obs, None, target)
    mse = np.mean((b.predict(obs) - target) ** 2)
    assert mse == pytest.approx(last, rel=1e-3)
    assert last < first
    assert mse < 0.1 * np.var(target), (mse, np.var(target))  # far better than the mean


def test_mlp_baseline_is_seeded_and_leaves_global_rng_alone() -> None:
    import torch

    torch.manual_seed(123)
    expected = torch.rand(1)
    torch.manual_seed(123)
    nets = [MLPValueBaseline(3, hidden=(8,), seed=s) for s in (0, 0, 1)]
    assert torch.rand(1) == expected
    w = [next(b.net.parameters()).detach() for b in nets]
    assert torch.equal(w[0], w[1]) and not torch.equal(w[0], w[2])
    with pytest.raises(ValueError, match="3 entries"):
        nets[0].predict(np.zeros((2, 4)))
