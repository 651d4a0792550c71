"""``python -m madrl_fast.bench.curriculum`` on a tiny Pursuit curriculum (its arithmetic and
its errors; the speed itself is the bench's to show, not a test's)."""

import math

import pytest

from madrl_fast.bench import curriculum as bench

TINY = ["--env", "pursuit", "--lessons", "n_pursuers=2,3", "--batch-size", "240"]


def test_the_bench_splits_the_overhead_and_compares_with_plain_runs(capsys):
    result = bench.main([*TINY, "--iterations", "11", "--warmup", "0", "--rounds", "1"])
    out = capsys.readouterr().out
    assert "round 1: n_pursuers=2" in out and "round 1: n_pursuers=3" in out
    # The 11th iteration starts with the first trial evaluation (10 iterations a trial), which
    # is replayed on one wide env with the same score (the bench raises otherwise).
    assert "round 1: curriculum" in out and "1 trial evaluations" in out and "same scores" in out
    # Fractions of the trial's plain work; on so tiny a batch an evaluation may outlast it, so
    # only their sign and finiteness are the test's (their size is the bench's to show).
    for key in ("evaluation", "evaluation_one_env"):
        assert 0 < result[key] and math.isfinite(result[key]), key
    assert result["overhead"] == result["bookkeeping"] + result["evaluation"]
    assert math.isfinite(result["overhead_vs_plain_runs"])
    without = result["overhead_vs_plain_runs_without_evaluations"]
    assert without < result["overhead_vs_plain_runs"]


def test_attribution_splits_an_iteration_into_its_parts():
    # 4 iterations of 1 s: 0.9 s plain work each, one 0.2 s evaluation (2 iterations a trial).
    row = dict(
        seconds=[1.0] * 4, plain_s=3.6, eval_s=[0.2], wide_eval_s=[0.4], iterations_per_trial=2
    )
    parts = bench.attribution(row)
    assert parts["plain_s_per_iteration"] == pytest.approx(0.9)
    assert parts["bookkeeping"] == pytest.approx(0.2 / 3.6)
    assert parts["evaluation"] == pytest.approx(0.2 / 1.8)
    assert parts["evaluation_one_env"] == pytest.approx(0.4 / 1.8)
    assert parts["overhead"] == pytest.approx(parts["bookkeeping"] + parts["evaluation"])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--iterations", "0"], "--iterations"),
        (["--rounds", "0"], "--rounds"),
        (["--batch-size", "0"], "batch_size"),
        (["--lessons", "n_pursuers=2"], "at least 2 lessons"),
    ],
)
def test_bad_arguments_raise_a_clear_error(argv, message):
    with pytest.raises(ValueError, match=message):
        bench.main([*TINY, *argv])
