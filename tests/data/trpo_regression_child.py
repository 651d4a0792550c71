"""One case of ``tests/test_trpo_regression.py``, in a process of its own: trains the short
fixed-seed PS-TRPO run of ``CASE`` (``env-scheme-policy-baseline``) into ``RUN_DIR`` and prints
its fingerprint (final parameters, metrics rows without timings, evaluation returns) as JSON.

It runs the checkout on ``PYTHONPATH``: the current trainer (``train.train(run, learner)``) or
the pre-split one of commit 823f682 (``train.train(TrainConfig)``), which
``record_trpo_regression.py`` records the reference with.  The test and the recorder start it
with the same pinned numerics (``PINNED_NUMERICS``: scalar ATen kernels, MKL's compatible code
path), so that the reference does not depend on the CPU it was recorded on.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np

TINY_ENV = dict(x_size=6, y_size=6, n_pursuers=2, n_evaders=2, max_cycles=5, obs_range=3)
TINY_WATERWORLD = dict(n_pursuers=2, n_evaders=2, n_poison=2, n_coop=1, n_sensors=4, max_cycles=5)
TIMING = {"wall_time_s", "agent_steps_per_s", "sample_agent_steps_per_s"}
SETTINGS = dict(
    num_envs=3, iterations=3, eval_episodes=3, log_every=1000, progress=False, torch_threads=1,
    seed=5, env_reset_every=2,
)  # fmt: skip


def fingerprint(vector: np.ndarray) -> dict:
    """Sums and four fixed random projections of the parameter vector."""
    v = np.asarray(vector, np.float64)
    projections = np.random.default_rng(12345).standard_normal((4, v.size))
    return {"n": v.size, "sum": v.sum(), "abs_sum": np.abs(v).sum(), "projections": projections @ v}


def run_case(case: str, run_dir: str) -> dict:
    from madrl_fast import train
    from madrl_fast.nets import flat_params

    env, scheme, policy, baseline = case.split("-")
    env_options = dict(TINY_ENV if env == "pursuit" else TINY_WATERWORLD)
    learning = dict(scheme=scheme, policy=policy, baseline=baseline, batch_size=24, hidden=(16,))
    if hasattr(train, "TrainConfig"):  # the pre-split trainer: one config
        config = train.TrainConfig(env=env, env_options=env_options, run_dir=run_dir,
                                   **SETTINGS, **learning)  # fmt: skip
        result = train.train(config)
        read_metrics = train.read_metrics
    else:
        from madrl_fast.algos.trpo import TRPOConfig
        from madrl_fast.runner import RunConfig
        from madrl_fast.runner.metrics import read_metrics

        run = RunConfig(env=env, env_options=env_options, run_dir=run_dir, **SETTINGS)
        result = train.train(run, TRPOConfig(**learning))
    params = fingerprint(flat_params(train.load_run(run_dir)["policy"]).numpy())
    rows = [
        {k: (None if isinstance(v, float) and math.isnan(v) else v)
         for k, v in row.items() if k not in TIMING}
        for row in read_metrics(f"{run_dir}/metrics.csv")
    ]  # fmt: skip
    return {
        "params": {k: np.asarray(v).tolist() for k, v in params.items()},
        "metrics": rows,
        "eval_returns": [float(x) for x in result["eval"]["returns"]],
    }


if __name__ == "__main__":
    print(json.dumps(run_case(sys.argv[1], sys.argv[2])))
