"""``RunConfig.budget_clock``: a time budget in CPU seconds (the process and its
multiprocessing children), what the experiment grids use so that sharing a core buys no less
training."""

from __future__ import annotations

import json
import multiprocessing
import time

import pytest
import torch

from madrl_fast import train
from madrl_fast.experiments import grid
from madrl_fast.experiments.cells import Cell
from madrl_fast.runner import RunConfig, clock, loop
from tests.test_train import tiny_config


def _spin(seconds: float) -> None:
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass


def test_cpu_seconds_counts_live_and_ended_child_processes():
    ctx = multiprocessing.get_context("fork")
    before = clock.cpu_seconds()
    child = ctx.Process(target=_spin, args=(0.6,))
    child.start()
    while child.is_alive() and clock._live_child_cpu(child.pid) < 0.3:
        time.sleep(0.02)
    live = clock.cpu_seconds() - before  # the parent only sleeps: most of this is the child's
    child.join()
    ended = clock.cpu_seconds() - before
    assert live >= 0.3 and ended >= 0.55 and ended >= live


def test_a_cpu_budget_runs_on_the_cpu_clock_and_is_checkpointed(tmp_path, capsys, monkeypatch):
    # A fake CPU clock that races ahead: the run must stop on it, while its wall clock has
    # plenty of budget left.
    ticks = iter(range(0, 10**6, 40))
    monkeypatch.setattr(loop, "cpu_seconds", lambda: float(next(ticks)))
    monkeypatch.setattr(clock, "cpu_seconds", lambda: float(next(ticks)))
    run, learner = tiny_config(
        tmp_path / "run", iterations=50, time_budget_minutes=3.0, budget_clock="cpu"
    )
    result = train.train(run, learner)
    capsys.readouterr()
    assert result["stop_reason"] == "time_budget" and 1 <= result["iteration"] < 10
    counters = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["runner"]
    assert counters["cpu_time_s"] == pytest.approx(40.0 * result["iteration"])
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["run"]["budget_clock"] == "cpu"


def test_the_wall_clock_ignores_cpu_time(tmp_path, capsys, monkeypatch):
    ticks = iter(range(0, 10**6, 40))
    monkeypatch.setattr(loop, "cpu_seconds", lambda: float(next(ticks)))
    run, learner = tiny_config(tmp_path / "run", iterations=4, time_budget_minutes=3.0)
    result = train.train(run, learner)
    capsys.readouterr()
    assert result["stop_reason"] == "iterations" and result["iteration"] == 4


def test_the_grid_budgets_new_cells_in_cpu_time_and_resumes_on_their_clock(tmp_path):
    out = tmp_path / "out"
    cell = Cell("pursuit", "trpo", 0, 10.0)
    new = grid.status(out, cell)
    assert new.state == "new"
    assert grid.command(new, ())[-2:] == ["--budget-clock", "cpu"]
    directory = grid.run_dir(out, cell)
    directory.mkdir(parents=True)
    runner = {"iteration": 3, "agent_steps": 9, "wall_time_s": 300.0, "cpu_time_s": 120.0}
    torch.save({"format": loop.CHECKPOINT_FORMAT, "runner": runner}, directory / "checkpoint.pt")
    for budget_clock, minutes_left in (("cpu", 8.0), ("wall", 5.0)):
        config = {"run": {"budget_clock": budget_clock}}
        (directory / "config.json").write_text(json.dumps(config))
        s = grid.status(out, cell)
        assert s.state == "resume" and s.minutes_left == pytest.approx(minutes_left)
        assert "--budget-clock" not in grid.command(s, ())


def test_cpu_budget_is_refused_with_ray():
    with pytest.raises(ValueError, match="budget_clock"):
        RunConfig(backend="ray", budget_clock="cpu")
    with pytest.raises(ValueError, match="budget_clock"):
        RunConfig(budget_clock="cpu-ish")
