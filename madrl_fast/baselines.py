"""Value baselines for the policy-gradient learners: REF's linear feature baseline and an MLP.

Both share one interface over agent-step rows (parameter sharing pools every agent's steps):

* ``fit(obs[N, *obs_shape], t[N], returns[N]) -> float``: regress the returns, report the MSE
  on the fitted rows afterwards;
* ``predict(obs[N, *obs_shape], t[N]) -> values[N]`` float32, 0 before the first fit;
* ``state_dict()`` / ``load_state_dict(state)``: everything a fit continues from (tensors and
  Python scalars only, for ``torch.load(weights_only=True)``).

``t`` is each row's time step within its episode (``rollout.episode_time_index``); the MLP
ignores it.  Observations are flattened per row.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

OBS_CLIP = 10.0  # spec 5.5: observations are clipped to [-10, 10] before featurisation
TIME_SCALE = 100.0  # spec 5.5: time features are powers of t / 100


def _rows(obs: np.ndarray, n: int | None = None) -> np.ndarray:
    """(N, *obs_shape) -> (N, D), checking ``N`` against ``n`` when given."""
    obs = np.asarray(obs)
    if obs.ndim < 1 or (n is not None and obs.shape[0] != n):
        raise ValueError(f"obs must have shape (N, ...) with N = {n}, got {obs.shape}")
    return obs.reshape(obs.shape[0], -1)


def _vector(x: np.ndarray, n: int, name: str) -> np.ndarray:
    x = np.asarray(x)
    if x.shape != (n,):
        raise ValueError(f"{name} must have shape {(n,)}, got {x.shape}")
    return x


def _check_kind(state: dict[str, Any], kind: str) -> None:
    if state.get("kind") != kind:
        raise ValueError(f"baseline state of kind {state.get('kind')!r}, expected {kind!r}")


def _ridge_solve(lhs: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solves ``lhs @ w = rhs`` (a module-level hook so tests can make it fail)."""
    return np.linalg.solve(lhs, rhs)


class LinearFeatureBaseline:
    """REF's linear baseline (spec 5.5): ridge regression of returns on hand-made features.

    Features of a row with flattened observation ``o`` (D entries) at episode time ``t``
    (2 D + 4 columns):

    ======================= ==================================
    columns                 feature
    ======================= ==================================
    ``[0, D)``              ``o_c = clip(o, -10, 10)``
    ``[D, 2 D)``            ``o_c ** 2`` (element-wise)
    ``2 D``, ``2 D + 1``,   ``t / 100``, ``(t / 100) ** 2``,
    ``2 D + 2``             ``(t / 100) ** 3``
    ``2 D + 3``             1
    ======================= ==================================

    Args:
        reg_coeff: ridge regulariser added to the diagonal of ``X^T X``.  When a solution is
            not finite (or the solve fails) it is multiplied by 10 and the solve retried, up
            to ``max_attempts`` solves per fit.  If all fail, the previous coefficients are
            kept and a ``RuntimeWarning`` is issued.
        max_attempts: solves per fit.
    """

    def __init__(self, reg_coeff: float = 1e-5, max_attempts: int = 5) -> None:
        if not reg_coeff >= 0.0:
            raise ValueError(f"reg_coeff must be >= 0, got {reg_coeff}")
        if max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, got {max_attempts}")
        self.reg_coeff = float(reg_coeff)
        self.max_attempts = int(max_attempts)
        self.coeffs: np.ndarray | None = None  # (2 D + 4,) float64 after a successful fit
        self.reg_used: float | None = None  # regulariser of the last successful fit
        self._kept: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (obs, t, x)

    @staticmethod
    def features(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(N, 2 D + 4) float64 design matrix of ``obs[N, *obs_shape]`` at times ``t[N]``."""
        rows = _rows(obs)
        n, d = rows.shape
        s = _vector(t, n, "t").astype(np.float64) / TIME_SCALE  # (N,)
        # Written in place, column block by column block (no temporaries, no concatenation):
        # the same float64 operations as clip(o), o * o, s, s * s, s * s * s.
        x = np.empty((n, 2 * d + 4), np.float64)
        o = x[:, :d]
        o[...] = rows  # exact: float32 -> float64
        np.clip(o, -OBS_CLIP, OBS_CLIP, out=o)
        np.multiply(o, o, out=x[:, d : 2 * d])
        x[:, 2 * d] = s
        x[:, 2 * d + 1] = s * s
        x[:, 2 * d + 2] = s * s * s
        x[:, 2 * d + 3] = 1.0
        return x

    def fit(self, obs: np.ndarray, t: np.ndarray, returns: np.ndarray) -> float:
        """Solves ``(X^T X + reg I) w = X^T y`` for the rows' features X and returns y.

        The features of the last ``predict(..., keep_features=True)`` are reused when ``obs``
        and ``t`` are the very arrays it was given (the learner predicts, then fits, the same
        rows; the arrays must not change in between).

        Returns:
            mean squared error of the (possibly kept previous) fit on these rows.
        """
        kept, self._kept = self._kept, None
        if kept is not None and kept[0] is obs and kept[1] is t:
            x = kept[2]
        else:
            x = self.features(obs, t)  # (N, F)
        y = _vector(returns, x.shape[0], "returns").astype(np.float64)  # (N,)
        gram, moment = x.T @ x, x.T @ y  # (F, F), (F,)
        eye = np.eye(x.shape[1])
        reg = self.reg_coeff
        for _ in range(self.max_attempts):
            try:
                coeffs = _ridge_solve(gram + reg * eye, moment)
            except np.linalg.LinAlgError:
                coeffs = None
            if coeffs is not None and np.isfinite(coeffs).all():
                self.coeffs, self.reg_used = np.asarray(coeffs, np.float64), reg
                break
            reg *= 10.0
        else:
            warnings.warn(
                f"linear baseline fit failed ({self.max_attempts} solves up to reg={reg / 10:g}); "
                "keeping the previous coefficients",
                RuntimeWarning,
                stacklevel=2,
            )
        prediction = np.zeros_like(y) if self.coeffs is None else x @ self.coeffs
        return float(np.mean((prediction - y) ** 2))

    def state_dict(self) -> dict[str, Any]:
        coeffs = None if self.coeffs is None else torch.from_numpy(self.coeffs.copy())
        return {"kind": "linear", "coeffs": coeffs, "reg_used": self.reg_used}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        _check_kind(state, "linear")
        coeffs = state["coeffs"]
        self.coeffs = None if coeffs is None else coeffs.numpy().astype(np.float64)
        self.reg_used = state["reg_used"]

    def predict(self, obs: np.ndarray, t: np.ndarray, keep_features: bool = False) -> np.ndarray:
        """(N,) float32 values of ``obs[N, *obs_shape]`` at times ``t[N]``; 0 before a fit.

        ``keep_features``: hold these rows' features for the next ``fit`` on the same arrays.
        """
        n = np.shape(obs)[0]
        if self.coeffs is None and not keep_features:
            _vector(t, n, "t")
            return np.zeros(n, np.float32)
        x = self.features(obs, t)
        if keep_features:
            self._kept = (obs, t, x)
        if self.coeffs is None:
            return np.zeros(n, np.float32)
        if x.shape[1] != self.coeffs.shape[0]:
            raise ValueError(
                f"obs has {(x.shape[1] - 4) // 2} features per row, the baseline was fitted on "
                f"{(self.coeffs.shape[0] - 4) // 2}"
            )
        return (x @ self.coeffs).astype(np.float32)


class MLPValueBaseline:
    """A tanh MLP value function ``V(o)`` fitted by Adam on (obs, returns) minibatches.

    The net regresses standardised returns (mean and std of each fit's batch), so learning
    rate and initialisation do not depend on the task's reward scale; predictions are mapped
    back.  The optimiser state persists across fits.

    Args:
        obs_dim: flattened observation length D.
        hidden: hidden layer widths (spec 5.3: 100-50-25 tanh).
        lr: Adam learning rate.
        epochs: passes over the batch per fit.
        minibatch: rows per Adam step.
        seed: seeds the initial weights and the minibatch shuffling (global RNG untouched).
        device: torch device for the net.
    """

    def __init__(
        self,
        obs_dim: int,
        hidden: Sequence[int] = (100, 50, 25),
        lr: float = 1e-3,
        epochs: int = 5,
        minibatch: int = 256,
        seed: int = 0,
        device: str | torch.device = "cpu",
    ) -> None:
        if obs_dim < 1 or epochs < 1 or minibatch < 1:
            raise ValueError(
                f"obs_dim, epochs, minibatch must be >= 1, got {obs_dim}, {epochs}, {minibatch}"
            )
        self.obs_dim, self.epochs, self.minibatch = int(obs_dim), int(epochs), int(minibatch)
        self.device = torch.device(device)
        widths = [self.obs_dim, *hidden]
        layers: list[nn.Module] = []
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            for w_in, w_out in zip(widths[:-1], widths[1:], strict=True):
                layers += [nn.Linear(w_in, w_out), nn.Tanh()]
            layers.append(nn.Linear(widths[-1], 1))
        self.net = nn.Sequential(*layers).to(self.device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=lr)
        self._generator = torch.Generator().manual_seed(seed)
        self.return_mean, self.return_std = 0.0, 1.0
        self.fitted = False

    def _inputs(self, obs: np.ndarray) -> torch.Tensor:
        o = _rows(obs)
        if o.shape[1] != self.obs_dim:
            raise ValueError(f"obs must have {self.obs_dim} entries per row, got {o.shape[1]}")
        return torch.as_tensor(o, dtype=torch.float32, device=self.device)  # (N, D)

    def fit(self, obs: np.ndarray, t: np.ndarray | None, returns: np.ndarray) -> float:
        """``epochs`` shuffled passes of Adam on the MSE; ``t`` is ignored.

        Returns:
            mean squared error (in return units) on these rows after the fit.
        """
        x = self._inputs(obs)  # (N, D)
        y_np = _vector(returns, x.shape[0], "returns").astype(np.float64)
        self.return_mean, self.return_std = float(y_np.mean()), float(y_np.std()) + 1e-8
        y = torch.as_tensor((y_np - self.return_mean) / self.return_std, dtype=torch.float32)
        y = y.to(self.device)  # (N,) standardised targets
        n = x.shape[0]
        for _ in range(self.epochs):
            order = torch.randperm(n, generator=self._generator).to(self.device)
            for begin in range(0, n, self.minibatch):
                idx = order[begin : begin + self.minibatch]
                loss = torch.mean((self.net(x[idx]).squeeze(-1) - y[idx]) ** 2)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
        self.fitted = True
        with torch.no_grad():
            mse = torch.mean((self.net(x).squeeze(-1) - y) ** 2).item()
        return mse * self.return_std**2

    def state_dict(self) -> dict[str, Any]:
        """Weights, optimiser, shuffling stream and target scaling: all a fit continues from."""
        return {
            "kind": "mlp",
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self._generator.get_state(),
            "return_mean": self.return_mean,
            "return_std": self.return_std,
            "fitted": self.fitted,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        _check_kind(state, "mlp")
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._generator.set_state(state["generator"])
        self.return_mean, self.return_std = state["return_mean"], state["return_std"]
        self.fitted = state["fitted"]

    def predict(self, obs: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
        """(N,) float32 values of ``obs[N, *obs_shape]``; 0 before the first fit."""
        x = self._inputs(obs)
        if not self.fitted:
            return np.zeros(x.shape[0], np.float32)
        with torch.no_grad():
            v = self.net(x).squeeze(-1).cpu().numpy()  # (N,) standardised
        return (v * self.return_std + self.return_mean).astype(np.float32)


class PerAgentBaselines:
    """One baseline per agent (the concurrent scheme, spec 5.2) behind the single-baseline API.

    Rows are agent-step rows in ``(T, E, A)`` order flattened (``rollout.flat``), so row ``i``
    belongs to agent ``i % A``; each agent's baseline sees only its own rows.  (REF's runner
    passed one shared baseline object to every agent, a quirk not reproduced here.)
    """

    def __init__(self, baselines: Sequence[LinearFeatureBaseline | MLPValueBaseline]) -> None:
        if len(baselines) < 1:
            raise ValueError("PerAgentBaselines needs at least one baseline")
        self.baselines = list(baselines)

    def _split(self, n: int) -> int:
        agents = len(self.baselines)
        if n % agents:
            raise ValueError(f"{n} rows do not split evenly over {agents} agents")
        return agents

    def fit(self, obs: np.ndarray, t: np.ndarray, returns: np.ndarray) -> float:
        """Fits agent j's baseline on rows ``j::A``; returns the mean of their MSEs."""
        agents = self._split(len(obs))
        errors = [
            b.fit(obs[j::agents], t[j::agents], returns[j::agents])
            for j, b in enumerate(self.baselines)
        ]
        return float(np.mean(errors))

    def state_dict(self) -> dict[str, Any]:
        return {"kind": "per_agent", "agents": [b.state_dict() for b in self.baselines]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        _check_kind(state, "per_agent")
        for b, agent_state in zip(self.baselines, state["agents"], strict=True):
            b.load_state_dict(agent_state)

    def predict(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        agents = self._split(len(obs))
        out = np.zeros(len(obs), np.float32)
        for j, b in enumerate(self.baselines):
            out[j::agents] = b.predict(obs[j::agents], t[j::agents])
        return out
