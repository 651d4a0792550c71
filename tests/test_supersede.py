"""``--supersede``: finished cells set aside (kept) and trained again by the next call."""

from __future__ import annotations

import json
import os

import pytest

from madrl_fast.experiments import archive, cli, definitions, grid, report, supersede
from tests.test_experiments import TINY, pursuit_only


@pytest.fixture
def finished_grid(tmp_path, monkeypatch, capsys):
    """Table 2 on Pursuit only, both cells (global, local) finished at one tiny iteration."""
    monkeypatch.setitem(definitions.EXPERIMENTS, "table2", pursuit_only(definitions.table2))
    out = tmp_path / "results"
    argv = ["table2", "--out", str(out), *TINY]
    cli.main(argv)
    capsys.readouterr()
    cells = {dict(c.labels)["reward"]: c for c in definitions.EXPERIMENTS["table2"](1, None).cells}
    return out, argv, cells


def test_supersede_moves_a_cell_aside_and_the_next_call_trains_it_again(finished_grid, capsys):
    out, argv, cells = finished_grid
    old, kept = cells["global"], cells["local"]
    old_record = archive.load(out, old.key)
    data = cli.main([*argv, "--supersede", "--cells", "reward-global"])
    printed = capsys.readouterr().out
    assert f"superseded {old.key}" in printed and kept.key not in printed
    (dest,) = (out / supersede.SUPERSEDED_DIR).iterdir()
    # Everything the cell had moved, nothing of the other cell.
    assert (dest / "runs" / old.key / "eval.json").exists()
    assert (dest / "logs" / f"{old.key}.log").exists()
    assert json.loads((dest / "cells" / f"{old.key}.json").read_text()) == old_record
    assert not grid.run_dir(out, old).exists() and archive.load(out, old.key) is None
    assert grid.status(out, old).state == "new" and grid.status(out, kept).state == "done"
    # The report was rewritten without it.
    groups = {g["labels"]["reward"]: g for g in data["groups"]}
    assert groups["global"]["seeds"] == [] and groups["global"]["unfinished_seeds"] == [0]
    assert len(groups["local"]["seeds"]) == 1
    assert json.loads((out / "table2.json").read_text()) == data

    # The same command without --supersede trains only that cell again, from scratch.
    again = cli.main(argv)
    printed = capsys.readouterr().out
    assert printed.count("start ") == 1 and f"start  {old.key} (new" in printed
    assert all(len(g["seeds"]) == 1 for g in again["groups"])
    assert archive.load(out, old.key)["iteration"] == 1


def test_supersede_refuses_without_a_selection_or_with_other_actions(finished_grid, capsys):
    out, argv, _ = finished_grid
    with pytest.raises(SystemExit):
        cli.main([*argv, "--supersede"])
    assert "name the cells" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main([*argv, "--supersede", "--cells", "reward-global", "--report-only"])
    assert "use it alone" in capsys.readouterr().err
    assert not (out / supersede.SUPERSEDED_DIR).exists()


def test_supersede_refuses_a_running_cell_and_one_with_nothing_to_move(finished_grid, capsys):
    out, argv, cells = finished_grid
    directory = grid.run_dir(out, cells["global"])
    (directory / grid.LOCK_FILE).write_text(str(os.getpid()))  # a live grid process holds it
    with pytest.raises(SystemExit):
        cli.main([*argv, "--supersede", "--cells", "reward-global"])
    assert "is running" in capsys.readouterr().err
    assert (directory / "eval.json").exists() and not (out / supersede.SUPERSEDED_DIR).exists()
    grid.release_lock(directory)
    cli.main([*argv, "--supersede", "--cells", "reward-global"])
    with pytest.raises(SystemExit):  # already set aside: nothing left to move
        cli.main([*argv, "--supersede", "--cells", "reward-global"])
    assert "has a run directory or record to move" in capsys.readouterr().err


def test_supersede_puts_everything_back_when_the_report_cannot_be_written(
    finished_grid, monkeypatch
):
    out, _, cells = finished_grid
    cell = cells["global"]
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    exp = definitions.EXPERIMENTS["table2"](1, None)

    def refuse(*args, **kwargs):
        raise ValueError("refusing to overwrite the report")

    monkeypatch.setattr(report, "write", refuse)
    with pytest.raises(ValueError, match="refusing"):
        supersede.supersede(out, exp, [cell], stamp="s")
    after = sorted(p.relative_to(out) for p in out.rglob("*") if "superseded" not in p.parts)
    assert after == before and grid.status(out, cell).state == "done"


def test_a_report_may_drop_only_the_seeds_it_is_told_to():
    old = {"groups": [{"labels": {"task": "pursuit", "reward": "global"}, "seeds": [{"seed": 0}]}]}
    new = {"groups": [{"labels": {"task": "pursuit", "reward": "global"}, "seeds": []}]}
    assert report.losses(old, new) == ["{'reward': 'global', 'task': 'pursuit'} seed 0"]
    meant = {((("task", "pursuit"), ("reward", "global")), 0)}
    assert report.losses(old, new, meant) == []
    assert report.losses(old, new, {((("task", "pursuit"), ("reward", "global")), 1)}) != []
