"""Per-env random streams drawn for a whole batch at once, without a Python loop over envs.

Envs implemented in numpy (rather than in a native kernel with one generator per env) still need
env ``e``'s random numbers to depend only on ``(seed, e)`` and on how many draws env ``e`` has
made: not on ``num_envs``, ``num_threads`` or which other envs reset.  :class:`CounterRng` does
it with counter-based splitmix64: env ``e`` has a key ``k_e = mix(mix(seed) ^ mix(e))`` and a
draw counter ``c_e``; its ``c``-th draw of ``m`` values hashes ``b = mix(k_e + (c + 1)·G)`` to
``mix(b + (j + 1)·G)`` for ``j < m`` (``G`` the 64-bit golden ratio), i.e. the first ``m``
outputs of a splitmix64 generator seeded with ``b``.  Every operation is a uint64 numpy array op
over all the rows of the call (multiplication wraps modulo 2**64, as the hash needs).
"""

from __future__ import annotations

import numpy as np

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MUL1 = np.uint64(0xBF58476D1CE4E5B9)
_MUL2 = np.uint64(0x94D049BB133111EB)
_TWO_PI = 2.0 * np.pi
_INV_2_53 = 1.0 / (1 << 53)


def mix64(z: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser on a uint64 array (a new array)."""
    z = z ^ (z >> np.uint64(30))
    z *= _MUL1
    z ^= z >> np.uint64(27)
    z *= _MUL2
    z ^= z >> np.uint64(31)
    return z


class CounterRng:
    """Independent uniform and normal streams for ``num_envs`` envs, keyed by ``(seed, env)``
    with ``env = first_env + row`` (a slice of a larger run's envs draws as they would there)."""

    def __init__(self, num_envs: int, seed: int, first_env: int = 0) -> None:
        self.num_envs = num_envs
        self._env_mix = mix64(np.arange(first_env, first_env + num_envs, dtype=np.uint64))
        self._offsets = np.zeros(0, np.uint64)  # (j + 1)·G, grown on demand
        self.seed(seed)

    def seed(self, seed: int, rows: np.ndarray | None = None) -> None:
        """Re-keys the envs ``rows`` (all when None) from ``(seed, env)``; counters restart."""
        if rows is None:
            rows = slice(None)
            self.keys = np.zeros(self.num_envs, np.uint64)
            self.counters = np.zeros(self.num_envs, np.uint64)
        seed_mix = mix64(np.array([seed], np.uint64))
        self.keys[rows] = mix64(seed_mix ^ self._env_mix[rows])
        self.counters[rows] = 0

    def bits(self, rows: np.ndarray | slice, m: int) -> np.ndarray:
        """``(len(rows), m)`` uint64 hashes: one draw of ``m`` values for each env of ``rows``."""
        if len(self._offsets) < m:
            self._offsets = (np.arange(1, m + 1, dtype=np.uint64) * GOLDEN).astype(np.uint64)
        self.counters[rows] += np.uint64(1)
        base = mix64(self.keys[rows] + self.counters[rows] * GOLDEN)
        return mix64(base[:, None] + self._offsets[None, :m])

    def uniform(self, rows: np.ndarray | slice, m: int, low: float, high: float) -> np.ndarray:
        """``(len(rows), m)`` float64 uniform on ``[low, high)`` (53-bit resolution)."""
        u = (self.bits(rows, m) >> np.uint64(11)).astype(np.float64) * _INV_2_53
        return low + (high - low) * u

    def normal(self, rows: np.ndarray | slice, m: int) -> np.ndarray:
        """``(len(rows), m)`` float64 standard normals (Box-Muller on pairs of hashes)."""
        half = (m + 1) // 2
        h = self.bits(rows, 2 * half) >> np.uint64(11)
        u1 = (h[:, :half].astype(np.float64) + 1.0) * _INV_2_53  # in (0, 1]: log is finite
        angle = h[:, half:].astype(np.float64) * (_TWO_PI * _INV_2_53)
        radius = np.sqrt(-2.0 * np.log(u1))
        out = np.empty((h.shape[0], 2 * half))
        np.multiply(radius, np.cos(angle), out=out[:, :half])
        np.multiply(radius, np.sin(angle), out=out[:, half:])
        return out[:, :m]
