"""``python -m madrl_fast.bench multiant`` runs end to end with well-formed numbers.

No timing thresholds: the targets are shown by the benchmark, never asserted here.
"""

from __future__ import annotations

import numpy as np

import madrl_fast
from madrl_fast import bench
from madrl_fast.bench import multiant as bench_multiant


def test_quick_multiant_bench_reports_the_physics_comparison() -> None:
    argv = ["multiant", "--quick", "--seconds", "0.01", "--warmup", "1"]
    r = bench.run([*argv, "--num-envs", "2", "64", "--num-threads", "1", "2"])
    assert r["task"] == "multiant" and r["config"]["n_legs"] == 4
    assert [(m["num_envs"], m["num_threads"]) for m in r["sweep"]] == [
        (2, 1),
        (64, 1),
        (2, 2),
        (64, 2),
    ]
    for m in r["sweep"]:
        assert m["n_agents"] == 4 and m["agent_steps_per_s"] > 0
    comp = r["physics_comparison"]
    assert [(row["num_envs"], row["num_threads"]) for row in comp["rows"]] == [(64, 1), (64, 2)]
    for row in comp["rows"]:
        for key in ("env_ms_per_step", "bare_ms_per_step", "loop_ms_per_step"):
            assert row[key] > 0, key
        assert row["overhead"] == 1 - row["bare_ms_per_step"] / row["env_ms_per_step"]
        assert row["vs_loop"] > 0
        assert 0 < row["overhead_in_call"] < 1  # env.step does more than batch.step, not less
        # The loop is one thread whatever the row's thread count: one timing per num_envs.
        assert row["loop_agent_steps_per_s"] == comp["rows"][0]["loop_agent_steps_per_s"]
    assert comp["vs_loop_best"] == max(row["vs_loop"] for row in comp["rows"])
    assert isinstance(comp["overhead_target_met"], bool)


def test_loop_baseline_computes_the_task() -> None:
    # The per-env loop must do the env's work, or the comparison means nothing: its rewards
    # are the REF reward of its own states (survival bonus minus costs, small velocities).
    with madrl_fast.make("multiant") as probe:
        model, tables, cfg = probe.model, probe.tables, probe.config
    loop = bench_multiant.LoopMultiAnt(model, tables, cfg, num_envs=3, seed=0)
    zero = np.zeros((3, 4, 2))
    loop.step(zero)
    assert loop.obs.shape == (3, 4, 41) and np.isfinite(loop.obs).all()
    assert (loop.rewards == loop.rewards[:, :1]).all()
    assert np.all(np.abs(loop.rewards - 1.0) < 1.0)  # zero torques: about the bonus
    loop.step(np.ones((3, 4, 2)))
    assert np.all(loop.rewards < 1.0 - 0.5 * 8 + 1.0)  # 0.5 * 8 * 1 of control cost
    assert (loop.steps == 2).all()
