"""``python -m madrl_fast.bench.curriculum`` on a tiny Pursuit curriculum (its arithmetic and
its errors; the speed itself is the bench's to show, not a test's)."""

import math

import pytest

from madrl_fast.bench import curriculum as bench

TINY = ["--env", "pursuit", "--lessons", "n_pursuers=2,3", "--batch-size", "240"]


def test_the_bench_compares_the_curriculum_with_plain_runs_of_its_lessons(capsys):
    result = bench.main([*TINY, "--iterations", "11", "--warmup", "0", "--rounds", "1"])
    out = capsys.readouterr().out
    assert "round 1: n_pursuers=2" in out and "round 1: n_pursuers=3" in out
    assert "round 1: curriculum" in out
    # The 11th iteration starts with the first trial evaluation (10 iterations a trial).
    assert 0 < result["evaluation_share"] < 1
    assert math.isfinite(result["overhead"])
    assert result["overhead_without_evaluations"] < result["overhead"]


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
