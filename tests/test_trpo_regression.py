"""PS-TRPO is unchanged by the runner/learner split: short fixed-seed runs of every scheme with
MLP and GRU policies reproduce the final parameters, every metrics row and the evaluation
returns recorded with the trainer before the split (``tests/data/trpo_regression.json``,
recorded at commit 823f682 with one torch thread)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from madrl_fast import train
from madrl_fast.algos.trpo import TRPOConfig
from madrl_fast.nets import flat_params
from madrl_fast.runner import RunConfig
from madrl_fast.runner.metrics import read_metrics

REFERENCE = json.loads((Path(__file__).parent / "data" / "trpo_regression.json").read_text())
TINY_ENV = dict(x_size=6, y_size=6, n_pursuers=2, n_evaders=2, max_cycles=5, obs_range=3)
TINY_WATERWORLD = dict(n_pursuers=2, n_evaders=2, n_poison=2, n_coop=1, n_sensors=4, max_cycles=5)
TIMING = {"wall_time_s", "agent_steps_per_s", "sample_agent_steps_per_s"}


def fingerprint(vector: np.ndarray) -> dict:
    """Sums and four fixed random projections of the parameter vector."""
    v = np.asarray(vector, np.float64)
    projections = np.random.default_rng(12345).standard_normal((4, v.size))
    return {"n": v.size, "sum": v.sum(), "abs_sum": np.abs(v).sum(), "projections": projections @ v}


def close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-7)


@pytest.mark.parametrize("case", sorted(REFERENCE))
def test_short_run_matches_the_pre_split_trainer(case, tmp_path, capsys):
    env, scheme, policy, baseline = case.split("-")
    run = RunConfig(
        env=env,
        env_options=dict(TINY_ENV if env == "pursuit" else TINY_WATERWORLD),
        num_envs=3,
        iterations=3,
        eval_episodes=3,
        log_every=1000,
        progress=False,
        torch_threads=1,
        seed=5,
        env_reset_every=2,
        run_dir=str(tmp_path / "run"),
    )
    learner = TRPOConfig(
        scheme=scheme, policy=policy, baseline=baseline, batch_size=24, hidden=(16,)
    )
    result = train.train(run, learner)
    capsys.readouterr()
    expected = REFERENCE[case]

    got = fingerprint(flat_params(train.load_run(tmp_path / "run")["policy"]).numpy())
    want = expected["params"]
    assert got["n"] == want["n"]
    for key in ("sum", "abs_sum"):
        assert close(got[key], want[key]), (key, got[key], want[key])
    assert all(close(g, w) for g, w in zip(got["projections"], want["projections"], strict=True))

    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    assert len(rows) == len(expected["metrics"])
    for row, ref in zip(rows, expected["metrics"], strict=True):
        assert set(row) - TIMING == set(ref)
        for key, value in ref.items():
            if isinstance(value, str):
                assert row[key] == value, key
            elif value is None:
                assert math.isnan(row[key]), key
            else:
                assert close(row[key], value), (key, row[key], value)
    assert np.allclose(result["eval"]["returns"], expected["eval_returns"], rtol=1e-6, atol=1e-7)
