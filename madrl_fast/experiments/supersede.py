"""``--supersede``: set finished cells aside so that the grid trains them again.

After a change to the code a cell exercises (a faster learner, a fixed bug) its result no
longer says what the code does.  ``supersede`` moves each selected cell's run directory
(``OUT/runs/<key>``), log (``OUT/logs/<key>.log``) and record (``OUT/cells/<key>.json``) under
``OUT/superseded/<UTC time>/`` (kept, not deleted: the old record stays beside the new one)
and rewrites the experiment's report without them; the ordinary command then trains them as
new cells, resumably.  A cell that another experiment shares (Fig. 3 reuses Table 4's) leaves
that one's report to be rewritten once the cell has trained again.  It refuses, moving
nothing, while a grid process runs one of the cells; when the report cannot be rewritten
(other results missing on this machine: ``report.write`` refuses), everything moved goes
back where it was.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from madrl_fast.experiments import archive, grid, report
from madrl_fast.experiments.cells import Cell
from madrl_fast.experiments.definitions import Experiment

SUPERSEDED_DIR = "superseded"


def _paths(out: Path, cell: Cell) -> dict[str, Path]:
    """What a cell has under ``out``, by the folder it lies in."""
    return {
        "runs": grid.run_dir(out, cell),
        "logs": grid.log_path(out, cell),
        archive.RECORDS_DIR: archive.record_path(out, cell.key),
    }


def supersede(
    out: Path, exp: Experiment, cells: list[Cell], stamp: str | None = None
) -> tuple[Path, list[Cell], dict[str, Any]]:
    """Moves what ``cells`` (cells of ``exp``) have under ``out`` to
    ``out/superseded/<stamp>/`` and rewrites ``exp``'s report without them; returns that
    folder, the cells that had something to move and the report's content.  ``stamp``
    defaults to the UTC time, ``20261225T1203Z``."""
    busy = [c.key for c in cells if grid.held(grid.run_dir(out, c))]
    if busy:
        raise ValueError(f"--supersede: a grid process is running {busy}; stop it first")
    present = [c for c in cells if any(p.exists() for p in _paths(out, c).values())]
    if not present:
        keys = [c.key for c in cells]
        raise ValueError(f"--supersede: none of {keys} has a run directory or record to move")
    dest = out / SUPERSEDED_DIR / (stamp or time.strftime("%Y%m%dT%H%MZ", time.gmtime()))
    moved: list[tuple[Path, Path]] = []
    try:
        for cell in present:
            for folder, path in _paths(out, cell).items():
                if path.exists():
                    target = dest / folder / path.relative_to(out / folder)
                    if target.exists():
                        raise ValueError(f"--supersede: {target} exists already; moved nothing")
                    target.parent.mkdir(parents=True, exist_ok=True)
                    path.rename(target)
                    moved.append((path, target))
        data = report.write(out, exp, dropping={(c.group, c.seed) for c in present})
    except BaseException:  # put back what moved: the cells stay as they were
        for path, target in reversed(moved):
            target.rename(path)
        raise
    return dest, present, data
