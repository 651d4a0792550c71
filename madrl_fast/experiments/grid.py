"""Running a grid of cells as separate training processes, resumably.

A cell's run directory tells its state: ``eval.json`` there means finished (skipped);
``checkpoint.pt`` without it means killed or stopped before its evaluation (resumed with the
budget it has left, or just evaluated when none is left).  Without a run directory, a record
in ``OUT/cells`` (:mod:`madrl_fast.experiments.archive`, written when a cell finishes) means
finished on another machine or checkout; nothing means a fresh start.  At most
``jobs`` cells run at once, each ``python -m madrl_fast.train`` with one torch thread and
``OMP_NUM_THREADS=1``, its output in ``OUT/logs/<key>.log``.  A cell that fails is reported and
the others go on.  Ctrl-C reaches the children too (same process group): each stops after its
iteration, checkpoints and evaluates, and a later call resumes what is left.

A cell's budget counts CPU time (``--budget-clock cpu``: its process and PS-A3C's worker
processes), so a cell that shares its core with other jobs trains as much as one on a core of
its own, only slower; cells started before the grids did this keep their wall-clock budget.
Each finished process of a cell adds ``{"wall_s", "cpu_s"}`` to the cell's
``grid_sessions.json``: its wall time and the CPU time it and its waited-for children used;
the report shows each seed's CPU share.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from madrl_fast.experiments import archive
from madrl_fast.experiments.cells import Cell, flags
from madrl_fast.runner.config import RUN_CONTROL_FIELDS
from madrl_fast.runner.files import write_json

GRID_FILE = "grid.json"  # OUT/grid.json: the --train-options every cell of OUT was run with
LOCK_FILE = ".grid.lock"  # in a cell's run directory while a grid process runs it (its pid)
SESSIONS_FILE = "grid_sessions.json"  # in a cell's run directory: its processes' wall/CPU time


@dataclass
class CellStatus:
    cell: Cell
    run_dir: Path
    state: str  # "done", "resume", "new"
    minutes_left: float  # training budget still to spend
    iteration: int = 0


def run_dir(out: Path, cell: Cell) -> Path:
    return out / "runs" / cell.key


def log_path(out: Path, cell: Cell) -> Path:
    """The cell's training output, appended to by every process that runs it."""
    return out / "logs" / f"{cell.key}.log"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def take_lock(directory: Path) -> bool:
    """Claims a cell for this process (False when a live grid process holds it: two
    experiment commands sharing an OUT never train one cell twice).  A dead holder's lock is
    taken over."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / LOCK_FILE
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            if held(directory):
                return False
            path.unlink(missing_ok=True)  # stale: its process is gone
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        return True
    return False


def held(directory: Path) -> bool:
    """A live grid process holds the cell's lock (it is training the cell now)."""
    try:
        holder = int((directory / LOCK_FILE).read_text() or "0")
    except (OSError, ValueError):
        return False
    return holder > 0 and _alive(holder)


def release_lock(directory: Path) -> None:
    (directory / LOCK_FILE).unlink(missing_ok=True)


def finished(directory: Path) -> bool:
    """The run in ``directory`` is over: its ``eval.json`` exists and is not that of a run
    stopped by a signal (which has budget left)."""
    return (directory / "eval.json").exists() and not _stopped_by_signal(directory)


def has_run(directory: Path) -> bool:
    """A run was started in ``directory`` on this machine (then it, not a record, decides)."""
    return any(
        (directory / name).exists() for name in ("config.json", "checkpoint.pt", "eval.json")
    )


def status(out: Path, cell: Cell) -> CellStatus:
    """Where ``cell`` stands in ``out`` (reads the checkpoint's counters for a resume)."""
    directory = run_dir(out, cell)
    recorded = archive.record_path(out, cell.key).exists()
    if finished(directory) or (not has_run(directory) and recorded):
        return CellStatus(cell, directory, "done", 0.0)
    if (directory / "checkpoint.pt").exists():
        from madrl_fast.runner.loop import read_checkpoint

        counters = read_checkpoint(directory / "checkpoint.pt")["runner"]
        used = counters["wall_time_s"]
        if budget_clock(directory) == "cpu":
            used = counters.get("cpu_time_s", used)
        left = max(0.0, cell.budget_minutes - used / 60.0)
        return CellStatus(cell, directory, "resume", left, int(counters["iteration"]))
    return CellStatus(cell, directory, "new", cell.budget_minutes)


def budget_clock(directory: Path) -> str:
    """The clock the cell's run counts its budget on (its config.json; "wall" before the
    grids used CPU time)."""
    try:
        return json.loads((directory / "config.json").read_text())["run"].get(
            "budget_clock", "wall"
        )
    except (OSError, ValueError, KeyError):
        return "wall"


SIGNAL_STOPS = ("SIGINT", "SIGTERM", "interrupted")


def _stopped_by_signal(directory: Path) -> bool:
    """A run stopped by Ctrl-C or SIGTERM evaluates too, but has budget left: not done."""
    try:
        return json.loads((directory / "eval.json").read_text()).get("stop_reason") in SIGNAL_STOPS
    except (OSError, ValueError):
        return True  # unreadable: evaluate again


def seeds_on_disk(out: Path) -> int:
    """1 + the highest seed of any cell directory under ``OUT/runs`` or record under
    ``OUT/cells`` (0 when none)."""
    seeds = [int(p.name[4:]) for p in (out / "runs").glob("**/seed*") if p.name[4:].isdigit()]
    return max(seeds + archive.recorded_seeds(out), default=-1) + 1


def record(out: Path, cell: Cell) -> dict[str, Any]:
    """Writes and returns the record of ``cell``'s finished run directory."""
    directory = run_dir(out, cell)
    extra = {"cpu_share": cpu_share(directory), "budget_clock": budget_clock(directory)}
    return archive.save_from_run(out, cell.key, directory, extra)


def check_train_options(out: Path, extra: tuple[tuple[str, str], ...]) -> None:
    """Every cell of one ``out`` runs with the same ``--train-option``s: recorded on first use,
    a different set later is refused (``ValueError``) rather than mixed into one table."""
    path = out / GRID_FILE
    wanted = [list(pair) for pair in extra]
    if path.exists():
        recorded = json.loads(path.read_text())["train_options"]
        if recorded != wanted:
            raise ValueError(
                f"--out {out} was run with --train-option {recorded}, not {wanted}: use another "
                "--out for other options"
            )
        return
    out.mkdir(parents=True, exist_ok=True)
    write_json(path, {"train_options": wanted})


def record_session(directory: Path, wall_s: float, cpu_s: float) -> None:
    """Appends one process's wall and CPU seconds to the cell's ``grid_sessions.json``."""
    path = directory / SESSIONS_FILE
    try:
        sessions = json.loads(path.read_text())
    except (OSError, ValueError):
        sessions = []
    sessions.append({"wall_s": round(wall_s, 3), "cpu_s": round(cpu_s, 3)})
    write_json(path, sessions)


def cpu_share(directory: Path) -> float | None:
    """CPU time over wall time of the cell's recorded processes (1.0: one busy core), None when
    none was recorded."""
    try:
        sessions = json.loads((directory / SESSIONS_FILE).read_text())
        wall = sum(x["wall_s"] for x in sessions)
        return sum(x["cpu_s"] for x in sessions) / wall if wall > 0 else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _reap(child: subprocess.Popen) -> tuple[int, float] | None:
    """``(exit status, CPU seconds)`` of a child that has ended, None while it runs."""
    pid, status, usage = os.wait4(child.pid, os.WNOHANG)
    if pid == 0:
        return None
    child.returncode = os.waitstatus_to_exitcode(status)
    return child.returncode, usage.ru_utime + usage.ru_stime


def command(s: CellStatus, extra: tuple[tuple[str, str], ...]) -> list[str]:
    """The ``madrl_fast.train`` command that moves the cell on."""
    base = [sys.executable, "-m", "madrl_fast.train"]
    if s.state == "new":  # the budget in CPU time (module docstring); a resume keeps the clock
        return base + s.cell.train_argv(str(s.run_dir), extra) + ["--budget-clock", "cpu"]
    control = tuple((k, v) for k, v in extra if k in RUN_CONTROL_FIELDS)
    args = ["--resume", str(s.run_dir), "--progress", "lines"]
    if s.minutes_left > 0.01:
        args += ["--time-budget", f"{s.minutes_left:.4f}"]
    else:  # the budget is spent: continue to the same iteration, i.e. only evaluate
        args += ["--iterations", str(max(1, s.iteration))]
    return base + args + flags(control)


def dry_run_lines(statuses: list[CellStatus], jobs: int) -> list[str]:
    lines = [f"{'state':7s} {'budget left':>11s}  cell"]
    for s in statuses:
        lines.append(f"{s.state:7s} {s.minutes_left:9.1f} m  {s.cell.key}")
    cpu = sum(s.minutes_left for s in statuses)
    todo = sum(s.state != "done" for s in statuses)
    lines.append(
        f"{todo} of {len(statuses)} cells to run: {cpu:.1f} CPU-minutes of training (plus each "
        f"cell's final evaluation), about {cpu / max(1, jobs):.1f} minutes with --jobs {jobs}"
    )
    return lines


EVAL_MARGIN_MIN = 3.0  # wall minutes a cell's final evaluation and start-up may take
CPU_SHARE_ESTIMATE = 0.9  # a cell's CPU time over wall time with a core of its own


def wall_minutes_needed(s: CellStatus, jobs: int) -> float:
    """An estimate of the wall minutes ``s`` still needs: its CPU budget at the share of a core
    each of ``jobs`` cells gets, plus the final evaluation."""
    cores = os.cpu_count() or 1
    share = CPU_SHARE_ESTIMATE * min(1.0, cores / jobs)
    return s.minutes_left / share + EVAL_MARGIN_MIN


def _next_that_fits(
    pending: list[CellStatus], jobs: int, deadline: float | None
) -> CellStatus | None:
    """Takes the first pending cell that can finish before ``deadline`` (``time.monotonic``
    seconds; None: the first); those that cannot stay pending."""
    for s in pending:
        if deadline is None or time.monotonic() + 60 * wall_minutes_needed(s, jobs) <= deadline:
            pending.remove(s)
            return s
    return None


def run(
    statuses: list[CellStatus],
    out: Path,
    jobs: int,
    extra: tuple[tuple[str, str], ...] = (),
    poll_s: float = 0.5,
    time_limit_min: float | None = None,
) -> dict[str, Any]:
    """Runs every cell that is not done, ``jobs`` at a time; returns ``{"ran", "failed",
    "deferred"}`` (``failed``: ``[(key, exit status, log path)]``).

    With ``time_limit_min``, a cell starts only if it is expected to finish within that many
    wall minutes of the call (``wall_minutes_needed``); the others are ``deferred``, left for a
    later call, so that a grid given a sitting's time ends no cell half-trained (a running
    cell is never cut)."""
    pending = [s for s in statuses if s.state != "done"]
    running: list[tuple[CellStatus, subprocess.Popen, Any, float]] = []
    ran: list[str] = []
    failed: list[tuple[str, int, str]] = []
    deadline = None if time_limit_min is None else time.monotonic() + 60 * time_limit_min
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    try:
        while pending or running:
            while pending and len(running) < jobs:
                s = _next_that_fits(pending, jobs, deadline)
                if s is None:
                    break
                if not take_lock(s.run_dir):
                    print(f"busy   {s.cell.key} (another grid process runs it)", flush=True)
                    continue
                log_file = log_path(out, s.cell)
                log_file.parent.mkdir(parents=True, exist_ok=True)
                s.run_dir.parent.mkdir(parents=True, exist_ok=True)
                log = open(log_file, "a")  # noqa: SIM115 (closed when the child ends)
                cmd = command(s, extra)
                log.write(f"$ {' '.join(cmd)}\n")
                log.flush()
                print(f"start  {s.cell.key} ({s.state}, {s.minutes_left:.1f} min)", flush=True)
                child = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
                running.append((s, child, log, time.perf_counter()))
            if not running:  # what is pending cannot finish within the time limit
                break
            time.sleep(poll_s)
            for item in list(running):
                s, child, log, started = item
                ended = _reap(child)
                if ended is None:
                    continue
                code, cpu_s = ended
                wall_s = time.perf_counter() - started
                running.remove(item)
                log.close()
                record_session(s.run_dir, wall_s, cpu_s)
                release_lock(s.run_dir)
                if code == 0:
                    if finished(s.run_dir):  # not when a signal stopped it
                        record(out, s.cell)
                    ran.append(s.cell.key)
                    share = f"{cpu_s / 60:.1f} CPU-min in {wall_s / 60:.1f} min"
                    print(f"done   {s.cell.key} ({share})", flush=True)
                else:
                    failed.append((s.cell.key, code, str(log_path(out, s.cell))))
                    print(f"FAILED {s.cell.key} (exit {code}; see its log)", flush=True)
    except KeyboardInterrupt:
        # The children got the same SIGINT: let them checkpoint and evaluate.
        print("interrupted: waiting for the running cells to stop (Ctrl-C again kills)")
        try:
            for _, child, _, _ in running:
                child.wait()
        except KeyboardInterrupt:
            for _, child, _, _ in running:
                child.kill()
        raise
    finally:
        for s, _, log, _ in running:
            log.close()
            release_lock(s.run_dir)
    for s in pending:
        need = wall_minutes_needed(s, jobs)
        print(f"later  {s.cell.key} (needs about {need:.0f} min: past --time-limit)", flush=True)
    return {"ran": ran, "failed": failed, "deferred": [s.cell.key for s in pending]}
