"""The Multi-Walker benchmark entry runs end to end: sweep, multiwalker_v9 ratios (one and two
threads) and the kernel profile.  No timing thresholds: speed is shown by the bench command."""

from __future__ import annotations

import pytest

from madrl_fast import bench

pytestmark = pytest.mark.filterwarnings(
    "ignore:The old environment creation API:DeprecationWarning"
)


def test_multiwalker_bench_reports_ratios_and_kernel_shares() -> None:
    pytest.importorskip("pettingzoo.sisl.multiwalker_v9")
    argv = ["multiwalker", "--quick", "--seconds", "0.02", "--warmup", "1"]
    argv += ["--num-envs", "1", "3", "--num-threads", "1", "2"]
    argv += ["--vs-pettingzoo", "--pz-seconds", "0.05"]
    r = bench.run(argv)
    assert r["preset"] == "pettingzoo" and r["config"]["n_walkers"] == 3
    assert {(m["num_envs"], m["num_threads"]) for m in r["sweep"]} == {
        (1, 1),
        (3, 1),
        (1, 2),
        (3, 2),
    }
    pz = r["pettingzoo"]
    assert pz["kwargs"]["n_walkers"] == 3 and pz["kwargs"]["terrain_length"] == 200
    assert pz["kwargs"]["shared_reward"] is True and pz["kwargs"]["fall_reward"] == -10.0
    assert pz["agent_steps_per_s"] > 0
    assert all(pz["ratio"][k] > 0 for k in ("num_envs_1", "best", "threads_2"))
    assert pz["ours_threads_2"]["num_threads"] == 2
    prof = r["kernel_profile"]
    assert prof["env_steps"] >= 3 and prof["physics_s"] > 0 and prof["lidar_s"] > 0
    parts = prof["physics_s"] + prof["lidar_s"] + prof["build_s"]
    assert parts == pytest.approx(prof["box2d_s"])
    assert parts <= prof["env_s"] <= prof["call_s"] <= prof["wall_s"]
    assert 0 <= prof["kernel_overhead"] <= prof["call_overhead"] < 1
    assert 0 <= prof["python_overhead"] < 1


def test_multiwalker_bench_paper_preset() -> None:
    r = bench.run(["multiwalker", "--quick", "--seconds", "0.02", "--preset", "paper"])
    assert r["config"]["per_walker_collision_groups"] is False
    assert r["sweep"][0]["n_agents"] == 3 and "kernel_profile" in r
