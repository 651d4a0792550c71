"""Crash safety of a run directory: SIGKILL at chosen points of every run file's write, then
resume; metrics.csv and checkpoint.pt agree after any kill, rewrites are atomic, torn rows are
dropped with a warning, stale temp files go on resume, files follow the umask; the messages for
damaged checkpoints and an unwritable ``--json``.

The kills run in one driver process (imports once) that forks a child per kill; each child
installs hooks on ``os.open``/``os.replace``/``os.write`` that SIGKILL it at the chosen call,
and the driver copies the run directory after each kill for the checks.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path
from typing import Any

import pytest
import torch

from madrl_fast import train
from madrl_fast.runner import RunConfig, files
from madrl_fast.runner.evaluate_cli import main as evaluate_main
from madrl_fast.runner.metrics import MetricsLog, MetricsWarning, read_metrics
from madrl_fast.runner.plot import plot_learning_curve
from tests.train_helpers import configs

ROOT = Path(__file__).resolve().parent.parent
TINY_ENV = dict(x_size=6, y_size=6, n_pursuers=2, n_evaders=2, max_cycles=5, obs_range=3)
TIMING_COLUMNS = {"wall_time_s", "agent_steps_per_s", "sample_agent_steps_per_s"}
ITERATIONS = 4
UMASK = 0o027
RUN_SETTINGS: dict[str, Any] = dict(
    env_options=TINY_ENV,
    num_envs=3,
    batch_size=24,
    iterations=ITERATIONS,
    hidden=[16],
    eval_episodes=2,
    log_every=1000,
    progress=False,
    torch_threads=1,
    checkpoint_every=1,
    seed=5,
)
RESUME = dict(iterations=ITERATIONS, eval_episodes=2, progress=False, torch_threads=1)

DRIVER = textwrap.dedent(
    """
    import json, os, shutil, signal, sys
    from pathlib import Path

    sys.path.insert(0, sys.argv[2])
    from madrl_fast import train
    from madrl_fast.runner import RunConfig
    from madrl_fast.runner.evaluate_cli import main as evaluate_main
    from tests.train_helpers import configs

    spec = json.loads(Path(sys.argv[1]).read_text())
    os.umask(spec["umask"])
    run_dir = Path(spec["run_dir"])

    def hooked(kill):
        verb, name, nth = kill.split(":")
        nth, seen, fd_names = int(nth), [0], {}
        real_open, real_replace, real_write = os.open, os.replace, os.write

        def due():
            seen[0] += 1
            return seen[0] == nth

        def die():
            os.kill(os.getpid(), signal.SIGKILL)

        def k_open(path, flags, mode=0o777, *args, **kwargs):
            base = Path(path).name
            if verb == "open" and base.startswith(f".{name}.") and due():
                real_open(path, flags, mode, *args, **kwargs)  # the temp exists, empty
                die()
            fd = real_open(path, flags, mode, *args, **kwargs)
            fd_names[fd] = base
            return fd

        def k_replace(src, dst, *args, **kwargs):
            if verb == "replace" and Path(dst).name == name and due():
                die()  # the temp is complete, never renamed
            return real_replace(src, dst, *args, **kwargs)

        def k_write(fd, data):
            if verb == "write" and fd_names.get(fd) == name and due():
                real_write(fd, data[: len(data) // 2])  # a torn row
                die()
            return real_write(fd, data)

        os.open, os.replace, os.write = k_open, k_replace, k_write

    for k, step in enumerate(spec["steps"]):
        pid = os.fork()
        if pid == 0:
            hooked(step["kill"])
            if step["action"] == "fresh":
                train.train(*configs(**spec["settings"], run_dir=str(run_dir)))
            elif step["action"] == "resume":
                train.train(RunConfig(resume=str(run_dir), **spec["resume"]), None)
            else:
                evaluate_main([str(run_dir), "--episodes", "2"])
            os._exit(0)  # not killed: the test sees exit status 0
        _, status = os.waitpid(pid, 0)
        killed = os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
        shutil.copytree(run_dir, Path(spec["snapshots"]) / str(k))
        print(json.dumps({"step": k, "killed": killed}), flush=True)
    """
)

# The chain of kills, one run directory: what each child does, where it dies, and what the
# directory must hold afterwards (checkpoint iteration, metrics iterations, stale temps).
CHAIN = [
    # The row of iteration 2 is written, its checkpoint not yet begun.
    dict(action="fresh", kill="open:checkpoint.pt:2", ckpt=1, rows=[1, 2], temps=1),
    # Resumed: row 2 dropped and redone; killed with checkpoint 2's temp complete.
    dict(action="resume", kill="replace:checkpoint.pt:1", ckpt=1, rows=[1, 2], temps=1),
    # Resumed: row 2, checkpoint 2, then row 3 torn in half.
    dict(action="resume", kill="write:metrics.csv:2", ckpt=2, rows=[1, 2], temps=0, torn=True),
    # Resumed: killed inside the atomic rewrite that drops the torn row: the file is as before.
    dict(action="resume", kill="replace:metrics.csv:1", ckpt=2, rows=[1, 2], temps=1, torn=True),
    # Resumed: killed inside config.json's rewrite (before metrics.csv is touched).
    dict(action="resume", kill="replace:config.json:1", ckpt=2, rows=[1, 2], temps=1, torn=True),
    # Resumed: trains to the end, killed writing eval.json.
    dict(action="resume", kill="replace:eval.json:1", ckpt=4, rows=[1, 2, 3, 4], temps=1),
    # Resumed at the end: evaluates again, killed writing learning_curve.png.
    dict(action="resume", kill="replace:learning_curve.png:1", ckpt=4, rows=[1, 2, 3, 4], temps=1),
    # The evaluate CLI killed writing eval_cli.json (it leaves the png's temp: resume cleans).
    dict(action="evaluate", kill="replace:eval_cli.json:1", ckpt=4, rows=[1, 2, 3, 4], temps=2),
]


def checkpoint_iteration(run_dir: Path) -> int:
    return torch.load(run_dir / "checkpoint.pt", weights_only=True)["runner"]["iteration"]


def temp_files(run_dir: Path) -> list[str]:
    return sorted(p.name for p in run_dir.iterdir() if p.name.endswith(".tmp"))


def rows_without_timing(run_dir: Path) -> list[dict[str, Any]]:
    """The rows without the clock columns, nan as the string "nan" (so that rows compare)."""
    return [
        {k: "nan" if v != v else v for k, v in row.items() if k not in TIMING_COLUMNS}
        for row in read_metrics(run_dir / "metrics.csv")
    ]


@pytest.fixture(scope="module")
def killed_chain(tmp_path_factory) -> dict[str, Any]:
    """Runs the chain of kills (once for the module) and an uninterrupted twin."""
    if not hasattr(os, "fork"):
        pytest.skip("needs os.fork")
    base = tmp_path_factory.mktemp("kills")
    spec = dict(
        umask=UMASK,
        run_dir=str(base / "run"),
        snapshots=str(base / "after"),
        settings=RUN_SETTINGS,
        resume=RESUME,
        steps=[dict(action=s["action"], kill=s["kill"]) for s in CHAIN],
    )
    (base / "spec.json").write_text(json.dumps(spec))
    (base / "driver.py").write_text(DRIVER)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, str(base / "driver.py"), str(base / "spec.json"), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
        env=env,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    reports = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    twin = base / "twin"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        train.train(*configs(**RUN_SETTINGS, run_dir=str(twin)))
    return dict(base=base, reports=reports, twin=twin)


@pytest.mark.parametrize("k", range(len(CHAIN)), ids=[s["kill"] for s in CHAIN])
def test_after_each_kill_metrics_and_checkpoint_agree(killed_chain, k: int) -> None:
    expect = CHAIN[k]
    assert killed_chain["reports"][k] == {"step": k, "killed": True}
    snapshot = killed_chain["base"] / "after" / str(k)
    assert checkpoint_iteration(snapshot) == expect["ckpt"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rows = read_metrics(snapshot / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == expect["rows"]
    # Every iteration the checkpoint covers has its row (extra rows past it are dropped later).
    assert set(range(1, expect["ckpt"] + 1)) <= {int(r["iteration"]) for r in rows}
    torn = [w for w in caught if issubclass(w.category, MetricsWarning)]
    assert bool(torn) == expect.get("torn", False)
    assert len(temp_files(snapshot)) == expect["temps"], temp_files(snapshot)
    # The learning curve draws from a torn file too (the torn row dropped).
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MetricsWarning)
        plot_learning_curve(snapshot / "metrics.csv", snapshot / "curve_check.png")
    assert (snapshot / "curve_check.png").stat().st_size > 0


def test_files_follow_the_umask(killed_chain) -> None:
    # Every file there was written by a child running under UMASK (learning_curve.png only
    # as the temp file its kill left).
    snapshot = killed_chain["base"] / "after" / str(len(CHAIN) - 1)
    # (curve_check.png, when there, was drawn by the test above, in this process.)
    names = sorted(
        p.name for p in snapshot.iterdir() if p.is_file() and p.name != "curve_check.png"
    )
    assert {"checkpoint.pt", "config.json", "metrics.csv", "eval.json"} <= set(names)
    assert any(name.startswith(".learning_curve.png.") for name in names)
    for name in names:
        mode = stat.S_IMODE((snapshot / name).stat().st_mode)
        assert mode == 0o666 & ~UMASK, (name, oct(mode))


def test_a_final_resume_completes_the_run_like_an_uninterrupted_one(killed_chain, capsys):
    run_dir = killed_chain["base"] / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MetricsWarning)
        result = train.train(RunConfig(resume=str(run_dir), **RESUME), None)
    printed = capsys.readouterr().out
    assert result["iteration"] == ITERATIONS
    assert "removed .eval_cli.json." in printed and "removed .learning_curve.png." in printed
    assert temp_files(run_dir) == []
    assert rows_without_timing(run_dir) == rows_without_timing(killed_chain["twin"])
    for name in ("eval.json", "learning_curve.png", "config.json"):
        assert (run_dir / name).stat().st_size > 0
    assert (
        json.loads((run_dir / "eval.json").read_text())["returns"]
        == json.loads((killed_chain["twin"] / "eval.json").read_text())["returns"]
    )


# ------------------------------------------------------------------ metrics.csv, in-process ---

FIELDS = ("iteration", "agent_steps", "global_return")


def write_rows(path: Path, text: str) -> None:
    path.write_bytes(text.encode())


def test_resume_keeps_the_rows_up_to_the_checkpoint_and_drops_torn_ones(tmp_path) -> None:
    path = tmp_path / "metrics.csv"
    write_rows(path, "iteration,agent_steps,global_return\n1,10,0.5\n2,20,nan\n3,30,0.7\n4,4")
    with pytest.warns(MetricsWarning, match=r"torn last row.*1 row\(s\) past the checkpoint"):
        log = MetricsLog(path, FIELDS, keep_until=2)
    assert path.read_text() == "iteration,agent_steps,global_return\n1,10,0.5\n2,20,nan\n"
    log.append({"iteration": 3, "agent_steps": 30, "global_return": 0.1}, sync=True)
    assert [r["iteration"] for r in read_metrics(path)] == [1.0, 2.0, 3.0]


def test_a_malformed_middle_row_is_dropped_with_a_warning(tmp_path) -> None:
    path = tmp_path / "metrics.csv"
    write_rows(path, "iteration,agent_steps,global_return\n1,10,0.5\n2,20\nx,1,2\n3,30,0.7\n")
    with pytest.warns(MetricsWarning, match="line 3 has 2 fields.*line 4 has no integer"):
        rows = read_metrics(path)
    assert [r["iteration"] for r in rows] == [1.0, 3.0]


def test_resume_leaves_an_agreeing_file_untouched(tmp_path) -> None:
    path = tmp_path / "metrics.csv"
    write_rows(path, "iteration,agent_steps,global_return\n1,10,0.5\n2,20,0.6\n")
    inode = path.stat().st_ino
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing to warn about
        MetricsLog(path, FIELDS, keep_until=2)
    assert path.stat().st_ino == inode  # not rewritten


def test_the_resume_rewrite_is_atomic(tmp_path, monkeypatch) -> None:
    path = tmp_path / "metrics.csv"
    before = "iteration,agent_steps,global_return\n1,10,0.5\n2,20,0.6\n3,30,0.7\n"
    write_rows(path, before)

    def failing_replace(src: Any, dst: Any) -> None:
        raise OSError("disk gone")

    monkeypatch.setattr(files.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk gone"), pytest.warns(MetricsWarning):
        MetricsLog(path, FIELDS, keep_until=1)
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.csv"]


def test_stale_temp_files_are_removed_and_others_kept(tmp_path) -> None:
    names = [".checkpoint.pt.abc123.tmp", ".metrics.csv.0123456789abcdef.tmp", ".other.tmp"]
    for name in [*names, "notes.txt"]:
        (tmp_path / name).write_text("x")
    removed = files.remove_stale_temp_files(tmp_path)
    assert sorted(p.name for p in removed) == sorted(names[:2])
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.tmp", "notes.txt"]


def test_atomic_writes_follow_the_umask(tmp_path) -> None:
    old = os.umask(0o077)
    try:
        files.write_json(tmp_path / "a.json", {"x": 1})
        files.save_checkpoint(tmp_path / "c.pt", {"x": torch.zeros(1)})
    finally:
        os.umask(old)
    for name in ("a.json", "c.pt"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o600
    os.umask(0o002)
    try:
        files.write_json(tmp_path / "b.json", {"x": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "b.json").stat().st_mode) == 0o664


# ----------------------------------------------------------------------------- messages ---


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    train.train(*configs(**{**RUN_SETTINGS, "iterations": 1}, run_dir=str(run_dir)))
    return run_dir


def test_a_truncated_checkpoint_is_named_as_damaged(finished_run, tmp_path, capsys) -> None:
    run_dir = tmp_path / "run"
    shutil.copytree(finished_run, run_dir)
    data = (run_dir / "checkpoint.pt").read_bytes()
    for cut in (0, 7, len(data) // 2, len(data) - 10):
        (run_dir / "checkpoint.pt").write_bytes(data[:cut])
        with pytest.raises(ValueError, match=r"checkpoint.pt: unreadable checkpoint: the file is"):
            files.load_checkpoint(run_dir / "checkpoint.pt")
    # The CLI's --resume says so in one line (cut in the middle: torch's bare OSError).
    (run_dir / "checkpoint.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(SystemExit):
        train.main(["--resume", str(run_dir), "--iterations", "2"])
    err = capsys.readouterr().err.strip()
    assert "checkpoint.pt" in err and "damaged" in err and len(err.splitlines()) == 1


def test_a_checkpoint_that_is_not_a_dict_is_refused(tmp_path) -> None:
    torch.save([1, 2, 3], tmp_path / "checkpoint.pt")
    with pytest.raises(ValueError, match="not a madrl_fast checkpoint .*a list"):
        files.load_checkpoint(tmp_path / "checkpoint.pt")


def test_evaluate_json_into_a_missing_directory_fails_before_evaluating(
    finished_run, tmp_path, capsys, monkeypatch
) -> None:
    import madrl_fast.runner.evaluate_cli as cli

    monkeypatch.setattr(cli, "evaluate_learner", lambda *a, **k: pytest.fail("evaluated"))
    with pytest.raises(SystemExit):
        evaluate_main([str(finished_run), "--json", str(tmp_path / "missing" / "out.json")])
    err = capsys.readouterr().err
    assert "--json" in err and "does not exist" in err
