"""``python -m madrl_fast.bench train``: the training loop's rates and breakdown, on tiny runs.

No timing thresholds: the numbers must exist, be positive and add up, and timing must change
nothing a run computes.
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from madrl_fast import timing, train
from madrl_fast.algos.trpo import TRPOConfig
from madrl_fast.bench import cli
from madrl_fast.bench import train as bench_train
from madrl_fast.nets import flat_params
from madrl_fast.runner import RunConfig

TINY_PURSUIT = [
    "--env-option",
    "x_size=6",
    "--env-option",
    "y_size=6",
    "--env-option",
    "n_pursuers=2",
    "--env-option",
    "n_evaders=2",
    "--env-option",
    "max_cycles=8",
    "--env-option",
    "obs_range=3",
    "--num-envs",
    "2",
]


def _args(*extra: str) -> list[str]:
    return ["--iterations", "2", "--warmup", "1", *TINY_PURSUIT, *extra]


def test_trpo_rates_and_a_breakdown_that_adds_up():
    args = bench_train.parse_args(_args("--set", "batch_size=32", "--set", "hidden=(8,)"))
    result = bench_train.measure(args)
    assert result["iterations"] == 2 and result["agent_steps_per_iteration"] == 32
    assert result["agent_steps_per_s"] > 0 and result["sample_agent_steps_per_s"] > 0
    assert result["agent_steps_per_cpu_s"] > 0
    assert "iteration_done" not in vars(timing.TIMER)  # the CPU marks' wrapper is gone
    # sampling alone is faster than the whole loop it is part of
    assert result["sample_agent_steps_per_s"] > result["agent_steps_per_s"]
    b = result["breakdown"]
    for name in (
        "sample/policy_forward",
        "sample/action_sampling",
        "sample/env_step",
        "sample/buffer_writes",
        "update/advantages",
        "update/baseline_fit",
        "update/policy_step/gradient",
        "update/policy_step/fvp_cg",
        "update/policy_step/line_search",
        "logging",
        "checkpoint",
    ):
        assert b[name] > 0, name
    parts = ["sample/policy_forward", "sample/action_sampling", "sample/env_step"]
    parts += ["sample/buffer_writes", "sample/episode_hooks", "sample/other"]
    assert sum(b[n] for n in parts) == pytest.approx(b["sample"])
    steps = ["gradient", "fvp_cg", "line_search", "other"]
    assert sum(b[f"update/policy_step/{n}"] for n in steps) == pytest.approx(
        b["update/policy_step"]
    )
    lines = bench_train.format_result("current", result)
    assert any("fvp_cg" in line for line in lines) and "agent-steps/s" in lines[0]
    assert not timing.TIMER.enabled  # switched off again


def test_off_policy_learners_report_env_and_gradient_steps():
    options = ["--set", "learning_starts=0", "--set", "collect_steps=4", "--set", "batch_size=8"]
    args = bench_train.parse_args(_args("--algo", "dqn", *options))
    result = bench_train.measure(args)
    assert result["env_steps_per_s"] > 0 and result["gradient_steps_per_s"] > 0
    assert result["breakdown"]["update/gradient_step"] > 0
    assert "gradient steps/s" in bench_train.format_result("dqn", result)[1]


def test_timing_changes_nothing_a_run_computes(tmp_path, capsys):
    def params(name: str) -> np.ndarray:
        run = RunConfig(
            env_options=dict(
                x_size=6, y_size=6, n_pursuers=2, n_evaders=2, max_cycles=5, obs_range=3
            ),
            num_envs=2,
            iterations=2,
            eval_episodes=1,
            progress="off",
            seed=3,
            run_dir=str(tmp_path / name),
        )
        train.train(run, TRPOConfig(batch_size=16, hidden=(8,)))
        return flat_params(train.load_run(tmp_path / name)["policy"]).numpy()

    plain = params("off")
    timing.TIMER.enable()
    try:
        timed = params("on")
    finally:
        timing.TIMER.disable()
    capsys.readouterr()
    assert np.array_equal(plain, timed)
    assert len(timing.TIMER.iterations) == 2  # one record per iteration


def test_the_timer_is_one_shared_no_op_while_off():
    assert not timing.TIMER.enabled
    assert timing.section("a") is timing.section("b")
    records = len(timing.TIMER.iterations)
    with timing.section("a"):
        pass
    timing.iteration_done()
    assert len(timing.TIMER.iterations) == records


def test_arguments_are_checked_and_the_bench_entry_dispatches():
    with pytest.raises(SystemExit):
        bench_train.parse_args(["--algo", "trpo", "--workers", "2"])  # PS-A3C's flag
    with pytest.raises(SystemExit):
        bench_train.parse_args(["--set", "no-equals-sign"])
    assert bench_train.parse_args(["--algo", "a3c"]).workers == [1, 2]
    parsed = cli.parse_args(["train", "--algo", "ddpg", "--env", "multiwalker"])
    assert parsed.algo == "ddpg" and parsed.env == "multiwalker"
    argv = ["--algo", "a3c", "--workers", "1", "2", "--rounds", "3", "--baseline-rev", "X"]
    assert bench_train._strip([*argv, "--json", "o.json", "--iterations", "2"]) == [
        "--algo",
        "a3c",
        "--iterations",
        "2",
    ]


def test_a_variant_is_its_own_flags_and_leaves_the_others():
    args = bench_train.parse_args(
        ["--variant", "fvp=gauss_newton", "--variant", "fvp=gauss_newton", "torch_threads=2"]
    )
    assert args.variants == [
        [("fvp", "gauss_newton")],
        [("fvp", "gauss_newton"), ("torch_threads", 2)],
    ]
    label, flags = bench_train.variant_flags(args.variants[1])
    assert label == "fvp=gauss_newton torch_threads=2"
    assert flags == ["--set", "fvp='gauss_newton'", "--torch-threads", "2"]
    inner = bench_train.parse_args(flags)  # what the variant's subprocess parses
    assert inner.learner_options == [("fvp", "gauss_newton")] and inner.torch_threads == 2
    assert bench_train.variant_flags([("hidden", (8,))])[1] == ["--set", "hidden=(8,)"]
    argv = ["--variant", "fvp=gauss_newton", "torch_threads=2", "--iterations", "2"]
    assert bench_train._strip(argv) == ["--iterations", "2"]


def test_a_variant_is_measured_beside_the_current_code(capsys):
    argv = _args("--set", "batch_size=16", "--set", "hidden=(8,)", "--iterations", "1")
    results = bench_train.main([*argv, "--variant", "fvp=gauss_newton"])
    best = results["best"]  # keys end with the --num-envs label
    assert best["current fvp=gauss_newton 2 envs"]["learner"]["fvp"] == "gauss_newton"
    assert best["current 2 envs"]["learner"]["fvp"] == "autograd"
    assert best["ratio current fvp=gauss_newton / current 2 envs"]["agent_steps_per_s"] > 0
    assert "current fvp=gauss_newton / current 2 envs" in capsys.readouterr().out


def test_a_measurement_runs_in_a_subprocess_from_a_package_root():
    inner = _args("--set", "batch_size=16", "--set", "hidden=(8,)", "--iterations", "1")
    result = bench_train._subprocess_measure(inner, bench_train._repo_root(), None)
    assert isinstance(result, dict), result
    assert result["agent_steps_per_s"] > 0 and result["breakdown"]["sample"] > 0
    with pytest.raises(ValueError, match="no_such_field"):
        bench_train.measure(bench_train.parse_args([*inner, "--set", "no_such_field=1"]))


def test_a_git_revision_is_checked_out_and_removed(tmp_path):
    root = bench_train._repo_root()
    head = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.strip()
    worktree = bench_train.prepare_worktree(head, tmp_path, native=False)
    try:
        assert (worktree / "madrl_fast" / "bench" / "train.py").exists()
        assert (worktree / "madrl_fast" / "runner" / "loop.py").exists()
    finally:
        bench_train.remove_worktree(worktree)
    assert not worktree.exists()


def test_the_ceiling_measures_sampling_and_the_update_floor(capsys):
    argv = [*TINY_PURSUIT, "--iterations", "0", "--ceiling", "--ceiling-seconds", "0.01"]
    results = bench_train.main([*argv, "--set", "batch_size=64", "--set", "hidden=(8,)"])
    assert results["runs"] == {}  # --iterations 0: the ceiling only
    c = results["ceiling"]["2 envs"]
    assert c["num_envs"] == 2 and c["agents"] == 2
    rates = [c[k] for k in c if k.endswith("_per_s")]
    assert len(rates) == 4 and all(np.isfinite(r) and r > 0 for r in rates)
    # both together are slower than either alone, and the update floor slows the loop further
    both = c["sampling_ceiling_agent_steps_per_s"]
    assert both < min(c["forward_and_draw_agent_steps_per_s"], c["env_step_agent_steps_per_s"])
    assert c["loop_ceiling_agent_steps_per_s"] < both
    update = c["update"]
    assert update["batch_agent_steps"] == 64 and update["fvp"] == "autograd"
    assert set(update["fvp_s"]) == {"autograd", "gauss_newton"}
    assert update["cg_floor_s"] == pytest.approx(10 * update["fvp_s"]["autograd"])
    out = capsys.readouterr().out
    assert "conjugate gradient floor (10 autograd products)" in out


def test_the_ceiling_skips_what_it_cannot_floor_and_refuses_off_policy_learners():
    argv = [*TINY_PURSUIT, "--iterations", "0", "--ceiling", "--ceiling-seconds", "0.01"]
    results = bench_train.main(
        [*argv, "--set", "scheme='concurrent'", "--set", "batch_size=16", "--set", "hidden=(8,)"]
    )
    c = results["ceiling"]["2 envs"]
    assert "concurrent" in c["update"]["skipped"] and "loop_ceiling_agent_steps_per_s" not in c
    with pytest.raises(SystemExit):
        bench_train.parse_args(["--algo", "dqn", "--ceiling"])
    with pytest.raises(SystemExit):
        bench_train.parse_args(["--iterations", "0"])  # only with --ceiling
    with pytest.raises(SystemExit):
        bench_train.parse_args(["--ceiling", "--ceiling-seconds", "0"])
    assert bench_train._strip(["--ceiling", "--ceiling-seconds", "2", "--seed", "1"]) == [
        "--seed",
        "1",
    ]
