"""The experiment grids: cells, dry run, running, skipping and resuming, reports and figures.

The real grids take hours; these run the real definitions restricted to Pursuit, with
``--train-option``s that cut every cell to one tiny iteration and a 2-episode evaluation.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from madrl_fast.experiments import archive, cli, definitions, grid, plots, report
from madrl_fast.experiments.cells import Cell

TINY = [
    "--seeds",
    "1",
    "--jobs",
    "2",
    "--train-option",
    "iterations=1",
    "--train-option",
    "batch_size=240",
    "--train-option",
    "num_envs=2",
    "--train-option",
    "eval_episodes=2",
    "--train-option",
    "env_option=max_cycles=15",
    "--train-option",
    "progress=off",
]


def pursuit_only(make):
    def restricted(seeds, budget):
        exp = make(seeds, budget)
        exp.cells = [c for c in exp.cells if c.env == "pursuit"]
        return exp

    return restricted


def test_dry_run_lists_every_cell_and_its_cpu_time(tmp_path, capsys):
    cli.main(["table2", "--dry-run", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert out.count("new ") == 16  # 4 tasks x {global, local} x 2 seeds
    assert "16 of 16 cells to run: 440.0 CPU-minutes" in out  # 4 x 20 + 12 x 30
    assert "about 220.0 minutes with --jobs 2" in out
    assert not (tmp_path / "grid.json").exists()  # a dry run writes nothing


def test_cells_share_a_run_directory_when_only_defaults_differ():
    t2 = definitions.table2(1, None)
    t4 = definitions.table4(1, None)
    local = [c for c in t2.cells if c.env == "pursuit" and dict(c.labels)["reward"] == "local"]
    trpo = [c for c in t4.cells if c.env == "pursuit" and c.algo == "trpo"]
    assert local[0].key == trpo[0].key == "pursuit/trpo-defaults/b20-e50/seed0"
    glob = [c for c in t2.cells if c.env == "pursuit" and dict(c.labels)["reward"] == "global"]
    assert glob[0].key == "pursuit/trpo-reward-global/b20-e50/seed0"


def test_fig2_has_every_scheme_and_policy():
    exp = definitions.fig2(1, 5.0)
    assert exp.missing == []
    combos = {(c.env, dict(c.labels)["scheme"], dict(c.labels)["policy"]) for c in exp.cells}
    assert len(combos) == 3 * 3 + 3 * 3 * 2  # Pursuit with the CNN, the others MLP and GRU
    assert ("multiant", "centralized", "gru") in combos
    assert {c.budget_minutes for c in exp.cells} == {5.0}
    cnn = [c for c in exp.cells if dict(c.labels)["policy"] == "cnn"]
    assert cnn and all(c.env == "pursuit" for c in cnn)
    assert all(("env_option", "obs_layout=image_xy") in c.options for c in cnn)


def test_fig4_runs_the_large_task_on_two_envs():
    exp = definitions.fig4(1, None)
    assert [dict(c.labels)["policy"] for c in exp.cells] == ["mlp", "gru", "cnn"]
    for cell in exp.cells:
        argv = cell.train_argv("RUN")
        assert argv[argv.index("--num-envs") + 1] == "2"  # a training curve point every ~8 its
        assert "n_pursuers=200" in argv and "x_size=128" in argv and "n_catch=16" in argv
        policy = dict(cell.labels)["policy"]
        assert cell.key == f"pursuit/trpo-large-{policy}-num_envs-2/b20-e50/seed0"
    assert ("env_option", "obs_layout=image_xy") in exp.cells[2].options


def test_cells_picks_cells_by_key_in_the_order_given(tmp_path, capsys):
    argv = ["fig6", "--dry-run", "--out", str(tmp_path), "--cells", "curriculum/,n_walkers-10"]
    cli.main([*argv, "--seeds", "2"])
    keys = [line.split()[-1] for line in capsys.readouterr().out.splitlines() if "seed" in line]
    assert keys == [
        "multiwalker/trpo-curriculum/b30-e50/seed0",
        "multiwalker/trpo-curriculum/b30-e50/seed1",
        "multiwalker/trpo-n_walkers-10/b30-e50/seed0",
        "multiwalker/trpo-n_walkers-10/b30-e50/seed1",
    ]
    cli.main(["fig6", "--dry-run", "--out", str(tmp_path), "--cells", "seed1,curriculum"])
    keys = [line.split()[-1] for line in capsys.readouterr().out.splitlines() if "seed" in line]
    assert len(keys) == 9 and all(k.endswith("seed1") for k in keys[:7])  # each cell once
    assert keys[7:] == [
        "multiwalker/trpo-curriculum/b30-e50/seed0",
        "multiwalker/trpo-curriculum-5trials/b30-e50/seed0",
    ]


def test_bad_arguments_are_refused(tmp_path, capsys):
    for argv, message in (
        (["table2", "--seeds", "0"], "--seeds"),
        (["table2", "--jobs", "0"], "--jobs"),
        (["table2", "--budget-minutes", "-1"], "--budget-minutes"),
        (["table2", "--time-limit", "0"], "--time-limit"),
        (["table2", "--train-option", "nonsense"], "FLAG=VALUE"),
        (["table2", "--train-option", "no_such_flag=1", "--dry-run"], "no-such-flag"),
        (["fig6", "--cells", "curriculum,n_walkers-12", "--dry-run"], "['n_walkers-12']"),
    ):
        with pytest.raises(SystemExit) as exc:
            cli.main([*argv, "--out", str(tmp_path)])
        assert exc.value.code == 2
        assert message in capsys.readouterr().err


def test_grid_runs_skips_resumes_and_reports(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(definitions.EXPERIMENTS, "table2", pursuit_only(definitions.table2))
    out = tmp_path / "results"
    argv = ["table2", "--out", str(out), *TINY]
    data = cli.main(argv)
    printed = capsys.readouterr().out
    assert printed.count("start ") == 2 and printed.count("done ") == 2
    groups = {g["labels"]["reward"]: g for g in data["groups"]}
    assert set(groups) == {"global", "local"}
    for reward, paper in (("global", "8.1"), ("local", "12.1")):
        g = groups[reward]
        assert g["paper"] == paper
        assert len(g["seeds"]) == 1 and g["unfinished_seeds"] == []
        assert g["policy"]["episodes"] == 2 and g["random"] is not None
        assert g["seeds"][0]["iteration"] == 1
    md = (out / "table2.md").read_text()
    assert "| Pursuit | global |" in md and "| 8.1 |" in md
    assert json.loads((out / "table2.json").read_text()) == json.loads(json.dumps(data))
    # Each cell's process left its wall and CPU time; the report shows the CPU share.
    for g in groups.values():
        (seed,) = g["seeds"]
        sessions = json.loads((Path(seed["run_dir"]) / grid.SESSIONS_FILE).read_text())
        assert len(sessions) == 1 and 0 < sessions[0]["cpu_s"] and 0 < sessions[0]["wall_s"]
        assert 0 < seed["cpu_share"] == pytest.approx(sessions[0]["cpu_s"] / sessions[0]["wall_s"])
        assert seed["budget_clock"] == "cpu"  # the grid's cells count CPU time
    table = md.split("Global return")[0]
    assert table.count(" %)") == 2 and "wall-clock budget)" not in table
    assert table.count("(1 iteration, ") == 2  # what each seed's budget bought

    # A second call finds both cells finished and starts nothing.
    cli.main(argv)
    assert "start " not in capsys.readouterr().out

    # A cell that lost its evaluation (killed after its last checkpoint) is resumed, which
    # here only evaluates: the budget of one iteration is spent.
    cell = [c for c in definitions.EXPERIMENTS["table2"](1, None).cells][0]
    directory = grid.run_dir(out, cell)
    (directory / "eval.json").unlink()
    assert grid.status(out, cell).state == "resume"
    cli.main(argv)
    printed = capsys.readouterr().out
    assert printed.count("start ") == 1 and f"{cell.key} (resume" in printed
    assert (directory / "eval.json").exists()
    assert len(json.loads((directory / grid.SESSIONS_FILE).read_text())) == 2
    log = (out / "logs" / f"{cell.key}.log").read_text()
    assert "--resume" in log and "--iterations 1" in log

    # The figures draw from finished runs: relabelled as figure groups, the two runs exercise
    # every figure's drawing code.
    exp = definitions.EXPERIMENTS["table2"](1, None)
    data = report.collect(out, exp)
    for g, policy in zip(data["groups"], ("mlp", "gru"), strict=True):
        g["labels"] = {"task": "pursuit", "scheme": "shared", "policy": policy, "method": policy}
    for name, draw in plots.FIGURES.items():
        path = tmp_path / f"{name}.png"
        draw(out, exp, data, path)
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name

    # A cell stopped by a signal evaluated too, but has budget left: it is resumed, not done.
    ev = json.loads((directory / "eval.json").read_text())
    (directory / "eval.json").write_text(json.dumps({**ev, "stop_reason": "SIGTERM"}))
    assert grid.status(out, cell).state == "resume"
    # ... and the report counts it as unfinished (its numbers are those of a partial run)
    stopped = report.collect(out, exp)["groups"][0]
    assert stopped["seeds"] == [] and stopped["unfinished_seeds"] == [0]
    assert stopped["policy"] is None
    (directory / "eval.json").write_text(json.dumps(ev))
    assert report.collect(out, exp)["groups"][0]["unfinished_seeds"] == []
    assert grid.seeds_on_disk(out) == 1

    # Other train options for the same OUT are refused, not mixed into its tables.
    with pytest.raises(SystemExit):
        cli.main([*argv, "--train-option", "num_threads=2"])
    assert "another --out" in capsys.readouterr().err


def _numbers(data):
    """A report's numbers, without where its runs lay."""
    return [
        (g["labels"], g["policy"], g["heuristic"], g["random"],
         [{k: v for k, v in s.items() if k != "run_dir"} for s in g["seeds"]])
        for g in data["groups"]
    ]  # fmt: skip


def test_a_fresh_clone_skips_and_reports_finished_cells_from_their_records(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setitem(definitions.EXPERIMENTS, "table2", pursuit_only(definitions.table2))
    out = tmp_path / "results"
    argv = ["table2", "--out", str(out), *TINY]
    data = cli.main(argv)
    exp = definitions.EXPERIMENTS["table2"](1, None)
    for cell in exp.cells:  # the grid recorded each cell when it finished
        record = archive.load(out, cell.key)
        ev = json.loads((grid.run_dir(out, cell) / "eval.json").read_text())
        assert record["policy"]["returns"] == ev["policy"]["returns"]
        assert record["random"]["returns"] == ev["random"]["returns"]
        assert record["curve"]["iteration"] == [1] and record["budget_clock"] == "cpu"
    # Another machine: the run directories stayed behind, the records came with the clone.
    shutil.rmtree(out / "runs")
    assert [grid.status(out, c).state for c in exp.cells] == ["done", "done"]
    capsys.readouterr()
    again = cli.main(argv)
    assert "start " not in capsys.readouterr().out
    assert _numbers(again) == _numbers(data)
    assert len(plots._curves(out, again, "iteration")) == 2  # figures draw from the records
    cli.main([*argv, "--refresh-baselines"])  # nothing to replay without the run directories
    assert capsys.readouterr().out.count("kept ") == 2

    # A report that would drop a finished seed (its record lost too) is refused, not written.
    archive.record_path(out, exp.cells[0].key).unlink()
    before = (out / "table2.json").read_text()
    with pytest.raises(SystemExit) as exc:
        cli.main([*argv, "--report-only"])
    assert exc.value.code == 2 and "refusing to overwrite" in capsys.readouterr().err
    assert (out / "table2.json").read_text() == before
    (out / "table2.json").unlink()  # the way to write the smaller report on purpose
    smaller = cli.main([*argv, "--report-only"])
    assert sorted(len(g["seeds"]) for g in smaller["groups"]) == [0, 1]


def test_losses_names_dropped_seeds_points_and_curves():
    seed = {"seed": 0, "curve": True}
    old = {"experiment": "fig3", "groups": [{"labels": {"task": "pursuit"}, "seeds": [seed]}],
           "points": [{"method": "curriculum", "n_walkers": 2, "episodes": 100}]}  # fmt: skip
    assert report.losses(old, old) == []
    no_curve = {**old, "groups": [{"labels": {"task": "pursuit"}, "seeds": [{"seed": 0}]}]}
    assert report.losses(old, {**no_curve, "experiment": "table2"}) == []  # tables draw none
    no_curve["groups"][0]["seeds"][0]["curve"] = False
    assert report.losses(old, no_curve) == ["the training curve of {'task': 'pursuit'} seed 0"]
    assert report.losses(old, {**old, "groups": [], "points": []}) == [
        "{'task': 'pursuit'} seed 0",
        "the training curve of {'task': 'pursuit'} seed 0",
        "the point curriculum at 2 walkers (100 episodes)",
    ]


def test_a_time_limit_starts_only_the_cells_that_can_finish_within_it(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setitem(definitions.EXPERIMENTS, "table2", pursuit_only(definitions.table2))
    argv = ["table2", "--out", str(tmp_path / "results"), *TINY, "--budget-minutes", "0.5"]
    cell = definitions.EXPERIMENTS["table2"](1, 0.5).cells[0]
    need = grid.wall_minutes_needed(grid.status(tmp_path / "results", cell), jobs=2)
    assert need == pytest.approx(0.5 / grid.CPU_SHARE_ESTIMATE + grid.EVAL_MARGIN_MIN)
    cli.main([*argv, "--time-limit", f"{need * 0.9:g}"])
    printed = capsys.readouterr().out
    assert "start " not in printed and printed.count("later ") == 2
    assert "2 cell(s) not started within --time-limit" in printed
    cli.main([*argv, "--time-limit", f"{need * 1.1:g}"])
    printed = capsys.readouterr().out
    assert printed.count("done ") == 2 and "later " not in printed


def test_a_cell_held_by_a_live_process_is_not_started_twice(tmp_path):
    directory = tmp_path / "cell"
    assert grid.take_lock(directory)
    assert not grid.take_lock(directory)  # our own live pid holds it
    grid.release_lock(directory)
    (directory / grid.LOCK_FILE).write_text("999999999")  # a pid that cannot exist
    assert grid.take_lock(directory)
    assert (directory / grid.LOCK_FILE).read_text() == str(os.getpid())


def test_a_failing_cell_is_reported_and_the_others_go_on(tmp_path, capsys):
    good = Cell("pursuit", "trpo", 0, 1.0, (("reward", "global"),), (("task", "pursuit"),))
    bad = Cell("pursuit", "trpo", 1, 1.0, (("env_option", "x_size=-3"),), (("task", "p"),))
    statuses = [grid.status(tmp_path, c) for c in (bad, good)]
    extra = (("iterations", "1"), ("batch_size", "240"), ("num_envs", "2"))
    extra += (("eval_episodes", "2"), ("env_option", "max_cycles=15"))
    outcome = grid.run(statuses, tmp_path, jobs=1, extra=extra)
    assert outcome["ran"] == [good.key]
    assert [f[0] for f in outcome["failed"]] == [bad.key]
    assert "x_size" in (tmp_path / "logs" / f"{bad.key}.log").read_text()


def test_table3_cells_and_the_cached_planner_section(tmp_path, monkeypatch):
    exp = definitions.table3(2, None)
    assert [c.seed for c in exp.cells] == [0, 1]
    cell = exp.cells[0]
    assert cell.eval_episodes == 100 and cell.budget_minutes == definitions.TABLE3_BUDGET
    assert ("env_option", "n_catch=2") in cell.options and ("preset", "paper") in cell.options
    assert cell.key == "pursuit/trpo-small5x5/b5-e100/seed0"

    # The planner runs once per OUT (its result cached); a stand-in keeps this test fast, the
    # planner itself is tested in test_planning.py.
    import madrl_fast.planning

    calls = []

    def planner(simulations, seed):
        calls.append((simulations, seed))
        g = {"mean": 5.03, "stderr": 0.002}
        return {
            "planner": {"episodes": simulations, "global_return": g},
            "team_return": {"mean": 10.06, "stderr": 0.004},
            "paper": {"PS-TRPO": (9.36, 0.52), "FIB": (9.29, 0.65)},
            "seed": seed,
            "fib_bound": 4.748,
            "states": 9262,
            "observations": [699, 699],
        }

    monkeypatch.setattr(madrl_fast.planning, "table3", planner)
    for _ in range(2):
        data = report.write(tmp_path, exp)
    assert calls == [(100, 0)]
    md = (tmp_path / "table3.md").read_text()
    assert "| pursuit-5x5 | PS-TRPO |" in md
    assert "| 9.36 ± 0.52 |" in md
    assert "global return 5.0300 ± 0.0020 over 100 simulations (paper: 9.29 ± 0.65)" in md
    assert data["groups"][0]["unfinished_seeds"] == [0, 1]


def test_fig6_points_for_fixed_counts_and_the_curriculum(tmp_path, monkeypatch, capsys):
    # Walker counts 2 and 3 only, 20-step episodes, one tiny iteration per cell.
    monkeypatch.setattr(definitions, "FIG6_WALKERS", (2, 3))
    monkeypatch.setattr(definitions, "FIG6_CURRICULUM", "n_walkers=2:3")
    out = tmp_path / "results"
    tiny = [a.replace("max_cycles=15", "max_cycles=20") for a in TINY]
    tiny += ["--train-option", "iterations_per_trial=1", "--train-option", "trials_per_round=1"]
    data = cli.main(["fig6", "--out", str(out), *tiny])
    capsys.readouterr()
    points = {(p["method"], p["n_walkers"]): p for p in data["points"]}
    methods = ("fixed n", "curriculum", "curriculum, 5 trials a round")
    assert set(points) == {(m, n) for m in methods for n in (2, 3)}
    assert points[("fixed n", 2)]["episodes"] == 2  # the run's own final evaluation
    assert points[("curriculum", 3)]["episodes"] == 50  # evaluated at every count
    curriculum_dir = [g for g in data["groups"] if g["labels"]["n_walkers"] == "2-10"]
    run_dir = curriculum_dir[0]["seeds"][0]["run_dir"]
    assert os.path.exists(os.path.join(run_dir, "eval_n_walkers3.json"))
    assert (out / "fig6.png").read_bytes()[:4] == b"\x89PNG"
    assert "| curriculum | 3 |" in (out / "fig6.md").read_text()
    # The evaluations at every count are in the records: a clone without the run directories
    # reports the same points.
    shutil.rmtree(out / "runs")
    assert cli.main(["fig6", "--out", str(out), *tiny, "--report-only"])["points"] == data["points"]


def test_refresh_baselines_replays_the_heuristic_and_random_on_the_same_episodes(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setitem(definitions.EXPERIMENTS, "table2", pursuit_only(definitions.table2))
    out = tmp_path / "results"
    argv = ["table2", "--out", str(out), *TINY]
    cli.main(argv)
    cell = definitions.EXPERIMENTS["table2"](1, None).cells[0]
    path = grid.run_dir(out, cell) / "eval.json"
    original = json.loads(path.read_text())
    # A stale column: what a cell finished under an older heuristic would hold.
    stale = {**original, "heuristic": {**original["heuristic"], "mean_return": 999.0}}
    stale["random"] = {**original["random"], "mean_return": -999.0, "returns": [-999.0] * 2}
    path.write_text(json.dumps(stale))
    capsys.readouterr()
    data = cli.main([*argv, "--refresh-baselines"])
    printed = capsys.readouterr().out
    assert "start " not in printed and f"refreshed {cell.key}: heuristic 999.0 ->" in printed
    new = json.loads(path.read_text())
    for name in ("heuristic", "random"):  # the same seeded episodes give the same returns
        assert new[name]["returns"] == pytest.approx(original[name]["returns"])
    assert new["returns"] == original["returns"]  # the trained policy is not replayed
    assert new["normalised_return"] == pytest.approx(original["normalised_return"])
    assert new["baselines_refreshed"]["previous_random_mean"] == -999.0
    mine = str(path.parent)
    (group,) = [g for g in data["groups"] if g["seeds"] and g["seeds"][0]["run_dir"] == mine]
    assert group["random"]["mean"] == pytest.approx(original["random"]["mean_return"])

    # Hand-written notes on the results are appended to the generated Markdown.
    (out / "table2.notes.md").write_text("#### Why\n\nmeasured: 1 < 2\n")
    cli.main([*argv, "--report-only"])
    md = (out / "table2.md").read_text()
    assert md.endswith("#### Why\n\nmeasured: 1 < 2\n") and "| Pursuit | global |" in md


def test_refresh_baselines_needs_a_finished_run(tmp_path):
    from madrl_fast.experiments import baselines

    with pytest.raises(FileNotFoundError, match="no eval.json"):
        baselines.refresh(tmp_path)


def test_each_seed_shows_what_its_budget_bought_and_its_clock():
    seed = {"iteration": 87, "agent_steps": 16_704_000, "cpu_share": 0.64, "budget_clock": "cpu"}
    assert report._seed_note(seed) == " (87 iterations, 16.7 M agent-steps, CPU 64 %)"
    one = {"iteration": 1, "agent_steps": 240, "cpu_share": 0.73, "budget_clock": "wall"}
    assert report._seed_note(one) == " (1 iteration, 240 agent-steps, CPU 73 %, wall-clock budget)"
    assert report._seed_note({"agent_steps": 24_000, "budget_clock": "cpu"}) == (
        " (24.0 k agent-steps)"
    )
    assert report._seed_note({"cpu_share": None, "budget_clock": "wall"}) == (
        " (wall-clock budget)"
    )
    assert report._seed_note({"cpu_share": None, "budget_clock": "cpu"}) == ""
