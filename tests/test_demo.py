"""``python -m madrl_fast.demo``: the heuristic and random lines, and a clear preset error."""

from __future__ import annotations

import re

import pytest

from madrl_fast import demo


def test_demo_prints_both_policies_with_standard_errors(capsys):
    demo.main(["pursuit", "--num-envs", "2", "--episodes", "3"])
    out = capsys.readouterr().out
    for name in ("heuristic", "random"):
        line = next(row for row in out.splitlines() if row.strip().startswith(name))
        assert re.search(r"global return +-?\d+\.\d+ ± \d+\.\d+ .*agent-steps/s", line), line


def test_demo_refuses_a_preset_the_task_lacks(capsys):
    with pytest.raises(SystemExit):
        demo.main(["multiant", "--preset", "pettingzoo"])
    assert "multiant has presets ['paper']" in capsys.readouterr().err
