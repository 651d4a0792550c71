"""PS-TRPO is unchanged by the runner/learner split: short fixed-seed runs of every scheme with
MLP and GRU policies reproduce the final parameters, every metrics row and the evaluation
returns of the trainer before the split (``tests/data/trpo_regression.json``, recorded by
``tests/data/record_trpo_regression.py`` with the trainer of commit 823f682).

Each run is a process of its own (``tests/data/trpo_regression_child.py``) with pinned
numerics: ATen's scalar kernels and MKL's compatible code path, one thread.  Without them the
SIMD width and MKL's per-CPU kernels round differently, and three TRPO iterations (conjugate
gradient, line search) grow that to a 1e-4..1e-2 relative difference between two x86 CPUs; with
them the reference holds across machines.  (It was first recorded without them on another
machine, and re-recorded so on 2026-12-17, from the same commit's trainer.)

The four GRU cases were re-recorded once more, with this checkout's trainer, when
``GRUPolicy.sequence`` began to compute every step's input path in one batched matmul
(2026-12-17): that sums the weight gradients in another order, which changes float32 rounding,
and three TRPO iterations grow it to ~1e-4.  The new sequence's gradient and Hessian-vector
products equal a plain per-step unroll's to 1e-10 in float64 (``tests/test_nets.py``), so the
pre-split behaviour is still what these cases pin, up to that rounding; the MLP cases remain the
pre-split trainer's own numbers.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
REFERENCE = json.loads((DATA / "trpo_regression.json").read_text())
PINNED_NUMERICS = {
    "ATEN_CPU_CAPABILITY": "default",
    "MKL_CBWR": "COMPATIBLE",
    "OPENBLAS_CORETYPE": "Prescott",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}


def close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-7)


def run_case(case: str, run_dir: Path) -> dict:
    """The child's fingerprint of ``case``, trained with this checkout's trainer."""
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, **PINNED_NUMERICS, "PYTHONPATH": str(root)}
    done = subprocess.run(
        [sys.executable, str(DATA / "trpo_regression_child.py"), case, str(run_dir)],
        env=env, cwd=root, capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("case", sorted(REFERENCE))
def test_short_run_matches_the_pre_split_trainer(case, tmp_path):
    got, expected = run_case(case, tmp_path / "run"), REFERENCE[case]

    want = expected["params"]
    assert got["params"]["n"] == want["n"]
    for key in ("sum", "abs_sum"):
        assert close(got["params"][key], want[key]), (key, got["params"][key], want[key])
    pairs = zip(got["params"]["projections"], want["projections"], strict=True)
    assert all(close(g, w) for g, w in pairs)

    assert len(got["metrics"]) == len(expected["metrics"])
    for row, ref in zip(got["metrics"], expected["metrics"], strict=True):
        assert set(row) == set(ref)
        for key, value in ref.items():
            if isinstance(value, str) or value is None:
                assert row[key] == value, key
            else:
                assert close(row[key], value), (key, row[key], value)
    assert np.allclose(got["eval_returns"], expected["eval_returns"], rtol=1e-6, atol=1e-7)
