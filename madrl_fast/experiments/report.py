"""An experiment's results: ``OUT/NAME.json`` (every cell, every seed) and ``OUT/NAME.md``.

A group is the cells that differ only in their seed.  Its number is the mean global return over
all its evaluation episodes (50 per seed, spec 5.8) ± the standard error of that mean; the
per-seed means are listed beside it, and the heuristic's and the random policy's numbers come
from the same evaluation episodes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from madrl_fast.experiments import archive, findings, grid
from madrl_fast.experiments.definitions import (
    PAPER_TABLE2,
    PAPER_TABLE4,
    TASK_NAMES,
    Experiment,
)
from madrl_fast.experiments.grid import finished, has_run, run_dir
from madrl_fast.runner.files import atomic_write_bytes, write_json


def _pooled(returns: list[float]) -> dict[str, Any]:
    r = np.asarray(returns, float)
    se = float(r.std(ddof=1) / math.sqrt(len(r))) if len(r) > 1 else None
    return {"mean": float(r.mean()), "stderr": se, "episodes": len(r)}


def cell_result(out: Path, cell: Any) -> dict[str, Any] | None:
    """The cell's evaluation digest, None when it has not finished (a run stopped by a signal
    evaluates too, but is to be resumed).  A finished run directory is read, and its record in
    ``OUT/cells`` rewritten from it; without a run directory the record is read."""
    directory = run_dir(out, cell)
    if has_run(directory):
        if not finished(directory):
            return None
        rec = grid.record(out, cell)
    else:
        rec = archive.load(out, cell.key)
        if rec is None:
            return None
    digest = {
        "seed": cell.seed,
        "key": cell.key,
        "run_dir": str(directory),
        "iteration": rec.get("iteration"),
        "agent_steps": rec.get("agent_steps"),
        "stop_reason": rec.get("stop_reason"),
        "cpu_share": rec.get("cpu_share"),
        "budget_clock": rec.get("budget_clock", "wall"),
        "curve": rec.get("curve") is not None,
    }
    for name in ("policy", "heuristic", "random"):
        r = rec.get(name)
        digest[name] = None if r is None else {k: r[k] for k in ("mean_return", "stderr")}
        digest[f"{name}_returns"] = None if r is None else r["returns"]
    return digest


def _count(n: int) -> str:
    """An agent-step count in a few digits: 240, 24.0 k, 16.7 M."""
    if n >= 1_000_000:
        return f"{n / 1e6:.1f} M"
    return f"{n / 1e3:.1f} k" if n >= 1_000 else str(n)


def _seed_note(seed: dict[str, Any]) -> str:
    """`` (87 iterations, 16.7 M agent-steps, CPU 64 %)`` after a seed's mean: what its budget
    bought, and whether that budget was wall-clock time."""
    parts = []
    if seed.get("iteration") is not None:
        its = seed["iteration"]
        parts.append(f"{its} iteration" + ("" if its == 1 else "s"))
    if seed.get("agent_steps") is not None:
        parts.append(f"{_count(seed['agent_steps'])} agent-steps")
    if seed.get("cpu_share"):
        parts.append(f"CPU {100 * seed['cpu_share']:.0f} %")
    if seed.get("budget_clock", "cpu") == "wall":
        parts.append("wall-clock budget")
    return f" ({', '.join(parts)})" if parts else ""


def paper_number(experiment: str, labels: dict[str, str]) -> str | None:
    if experiment == "table2":
        value = PAPER_TABLE2.get((labels["task"], labels["reward"]))
        return None if value is None else f"{value:g}"
    if experiment == "table3":
        from madrl_fast.planning.table3 import PAPER

        mean, spread = PAPER[labels["method"]]
        return f"{mean:g} ± {spread:g}"
    if experiment == "table4":
        value = PAPER_TABLE4.get((labels["task"], labels["method"]))
        return "n/a" if value is None else f"{value[0]:g} ± {value[1]:g}"
    return None


def collect(out: Path, exp: Experiment) -> dict[str, Any]:
    """Every group of ``exp`` with its finished seeds (the JSON written to ``OUT/NAME.json``)."""
    groups: dict[tuple, dict[str, Any]] = {}
    for cell in exp.cells:
        g = groups.setdefault(
            cell.group,
            {
                "labels": dict(cell.group),
                "env": cell.env,
                "algo": cell.algo,
                "options": [list(o) for o in cell.options],
                "budget_minutes": cell.budget_minutes,
                "eval_episodes": cell.eval_episodes,
                "seeds": [],
                "unfinished_seeds": [],
            },
        )
        result = cell_result(out, cell)
        if result is None:
            g["unfinished_seeds"].append(cell.seed)
        else:
            g["seeds"].append(result)
    rows = []
    for g in groups.values():
        for name in ("policy", "heuristic", "random"):
            pooled = [x for s in g["seeds"] if s[f"{name}_returns"] for x in s[f"{name}_returns"]]
            g[name] = _pooled(pooled) if pooled else None
        g["paper"] = paper_number(exp.name, g["labels"])
        rows.append(g)
    data = {
        "experiment": exp.name,
        "title": exp.title,
        "command": exp.command,
        "groups": rows,
        "missing": exp.missing,
    }
    if exp.name == "table3":
        data["planner"] = planner_result(out)
    if exp.name == "fig6":
        data["points"] = fig6_points(out, exp)
    data["findings"] = findings.check(data)
    return data


def curriculum_eval(out: Path, cell: Any, n_walkers: int) -> dict[str, Any] | None:
    """The curriculum policy of ``cell`` at ``n_walkers`` (``evaluate_learner``'s ``policy``
    entry): from the cell's record, else played on fresh envs from its run directory (once:
    kept in ``RUN_DIR/eval_n_walkers<n>.json`` and the record); None when neither is here."""
    name = archive.evaluation_name(n_walkers)
    recorded = (archive.load(out, cell.key) or {}).get("evaluations", {}).get(name)
    if recorded is not None:
        return recorded
    directory = run_dir(out, cell)
    if not finished(directory):
        return None
    path = directory / f"eval_n_walkers{n_walkers}.json"
    if not path.exists():
        from madrl_fast.runner.evaluate_cli import with_env_options
        from madrl_fast.runner.loop import evaluate_learner, load_run
        from madrl_fast.seeding import EVAL_SEED_KEY, seed_for

        loaded = load_run(directory)
        run = with_env_options(loaded["run"], loaded["learner"], {"n_walkers": n_walkers})
        seed = seed_for(run.seed, EVAL_SEED_KEY)
        result = evaluate_learner(run, loaded["learner"], cell.eval_episodes, seed,
                                  run.eval_deterministic)  # fmt: skip
        write_json(path, result)
    policy = json.loads(path.read_text())["policy"]
    archive.add_evaluation(out, cell.key, name, policy)
    return policy


def fig6_points(out: Path, exp: Experiment) -> list[dict[str, Any]]:
    """One point per (method, walker count): the fixed-n runs' own evaluations ("fixed n"), and
    each finished curriculum run evaluated at every count (pooled over seeds; the method is
    the cell's label without "PS-TRPO, ")."""
    from madrl_fast.experiments.definitions import FIG6_WALKERS

    points = []
    fixed: dict[int, list[float]] = {}
    for cell in exp.cells:
        labels = dict(cell.labels)
        result = cell_result(out, cell)
        if result is None:
            continue
        if labels["n_walkers"] != "2-10":
            fixed.setdefault(int(labels["n_walkers"]), []).extend(result["policy_returns"])
            continue
        method = labels["method"].removeprefix("PS-TRPO, ")  # "curriculum", or a variant
        for n in FIG6_WALKERS:
            ev = curriculum_eval(out, cell, n)
            if ev is not None:  # recorded without this count, and no run directory here
                points.append({"method": method, "n_walkers": n, "seed": cell.seed,
                               "returns": ev["returns"]})  # fmt: skip
    pooled: dict[tuple[str, int], list[float]] = {}
    for p in points:
        pooled.setdefault((p["method"], p["n_walkers"]), []).extend(p["returns"])
    for n, returns in fixed.items():
        pooled[("fixed n", n)] = returns
    return [
        {"method": method, "n_walkers": n, **_pooled(returns)}
        for (method, n), returns in sorted(pooled.items())
    ]


PLANNER_FILE = "table3_planner.json"


def planner_result(out: Path, simulations: int = 100, seed: int = 0) -> dict[str, Any]:
    """The exact planner's Table 3 entry, computed once (about a minute) and kept in
    ``OUT/table3_planner.json``."""
    path = out / PLANNER_FILE
    if path.exists():
        return json.loads(path.read_text())
    from madrl_fast.planning import table3

    result = table3(simulations=simulations, seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    write_json(path, result)
    return json.loads(path.read_text())


def _decimals(stderr: float | None) -> int:
    """Two decimals, more when the standard error needs them to show (two significant)."""
    if not stderr or not math.isfinite(stderr) or stderr >= 0.1:
        return 2
    return min(6, 1 - math.floor(math.log10(stderr)))


def _fmt(r: dict[str, Any] | None) -> str:
    if r is None:
        return "—"
    d = _decimals(r["stderr"])
    se = "" if r["stderr"] is None else f" ± {r['stderr']:.{d}f}"
    return f"{r['mean']:.{d}f}{se}"


def markdown(data: dict[str, Any]) -> str:
    """Our numbers beside the paper's, the heuristic's and the random policy's."""
    groups = data["groups"]
    label_names = list(groups[0]["labels"]) if groups else []
    head = [*label_names, "ours (mean ± s.e.)", "seeds: mean each", "budget", "paper"]
    head += ["heuristic", "random"]
    lines = [f"# {data['title']}", "", "| " + " | ".join(head) + " |"]
    lines.append("|" + "---|" * len(head))
    for g in groups:
        labels = [TASK_NAMES.get(v, v) for v in g["labels"].values()]
        seeds = ", ".join(
            f"{s['seed']}: {s['policy']['mean_return']:.2f}" + _seed_note(s) for s in g["seeds"]
        )
        if g["unfinished_seeds"]:
            seeds += (", " if seeds else "") + f"unfinished {g['unfinished_seeds']}"
        n = g["policy"]["episodes"] if g["policy"] else 0
        ours = _fmt(g["policy"]) + (f" ({n} episodes)" if n else "")
        row = [*labels, ours, seeds, f"{g['budget_minutes']:g} min", g["paper"] or "—"]
        row += [_fmt(g["heuristic"]), _fmt(g["random"])]
        lines.append("| " + " | ".join(row) + " |")
    if data.get("points"):
        lines += ["", "| method | walkers | return (mean ± s.e.) | episodes |", "|---|---|---|---|"]
        for p in data["points"]:
            lines.append(f"| {p['method']} | {p['n_walkers']} | {_fmt(p)} | {p['episodes']} |")
    planner = data.get("planner")
    if planner is not None:
        g, p = planner["planner"]["global_return"], planner["paper"]
        lines += [
            "",
            f"Exact planner (FIB + JESP, `python -m madrl_fast.planning --simulations "
            f"{planner['planner']['episodes']} --seed {planner['seed']}`): global return "
            f"{_fmt(g)} over {planner['planner']['episodes']} "
            f"simulations (paper: {p['FIB'][0]:g} ± {p['FIB'][1]:g}); FIB bound on the "
            f"discounted return {planner['fib_bound']:.3f}; {planner['states']} states, "
            f"observations {planner['observations']} per pursuer. The global return is the "
            "team mean; the team sum (both pursuers' local returns) is twice it, "
            f"{planner['team_return']['mean']:.2f} for the planner.",
        ]
    lines += findings.markdown(data.get("findings", []))
    if data["missing"]:
        lines += ["", "Not run:", ""]
        lines += [f"- {m}" for m in data["missing"]]
    lines += [
        "",
        "Global return, mean over every evaluation episode of every finished seed ± standard "
        "error; heuristic and random on the same episodes. Beside each seed: the iterations and "
        "agent-steps its budget bought, and its CPU time over its wall "
        "time where the grid recorded it (100 % is one busy core). Budgets count CPU time, so a "
        'lower share only means the seed took longer; a seed marked "wall-clock budget" (cells '
        "started before the grid counted CPU time) trained less than its budget says when its "
        "share is below 100 %.",
    ]
    if data.get("command"):
        lines += ["", f"Command: `{data['command']}` (each cell's budget as shown)."]
    return "\n".join(lines) + "\n"


CURVE_FIGURES = ("fig3", "fig4")  # drawn from the training curves of the cells


def _finished_seeds(data: dict[str, Any], with_curve: bool) -> set[tuple]:
    """(group labels, seed) of every finished seed of a report (``with_curve``: of those whose
    curve could be drawn; a report written before the records had the run directories)."""
    return {
        (tuple(sorted(g["labels"].items())), s["seed"])
        for g in data.get("groups", [])
        for s in g["seeds"]
        if not with_curve or s.get("curve", True)
    }


def losses(
    old: dict[str, Any], new: dict[str, Any], dropping: frozenset | set = frozenset()
) -> list[str]:
    """What a report ``new`` would drop from the report ``old`` it replaces: finished seeds,
    Fig. 6 points, training curves of a curve figure (run directories and records missing);
    ``dropping``: the (group labels, seed) pairs dropped on purpose (superseded cells)."""
    meant = {(tuple(sorted(labels)), seed) for labels, seed in dropping}
    gone = _finished_seeds(old, False) - _finished_seeds(new, False) - meant
    lost = [f"{dict(labels)} seed {seed}" for labels, seed in sorted(gone)]
    if new.get("experiment") in CURVE_FIGURES:
        gone = _finished_seeds(old, True) - _finished_seeds(new, True) - meant
        lost += [f"the training curve of {dict(pair[0])} seed {pair[1]}" for pair in sorted(gone)]
    points = {(p["method"], p["n_walkers"], p["episodes"]) for p in new.get("points") or []}
    lost += [f"the point {p['method']} at {p['n_walkers']} walkers ({p['episodes']} episodes)"
             for p in old.get("points") or []
             if (p["method"], p["n_walkers"], p["episodes"]) not in points]  # fmt: skip
    return lost


def write(out: Path, exp: Experiment, dropping: frozenset | set = frozenset()) -> dict[str, Any]:
    """Writes ``OUT/NAME.json`` and ``OUT/NAME.md`` (and the figure, for a figure); returns the
    JSON's content.  A hand-written ``OUT/NAME.notes.md`` (what limits the cells that fall short,
    with the measurements behind it) is appended to the Markdown as it is.

    Raises ``ValueError``, writing nothing, when the report would drop results that the one it
    replaces has (their run directories and records are not under ``OUT``): results are not
    lost to a report written on a machine that lacks them; ``dropping`` names the (group
    labels, seed) pairs it may drop (:mod:`madrl_fast.experiments.supersede`)."""
    data = collect(out, exp)
    previous = out / f"{exp.name}.json"
    if previous.exists():
        lost = losses(json.loads(previous.read_text()), json.loads(json.dumps(data)), dropping)
        if lost:
            raise ValueError(
                f"refusing to overwrite {previous}: it has {len(lost)} result(s) that neither a "
                f"run directory under {out / 'runs'} nor a record under {out / 'cells'} holds "
                f"here (first: {lost[0]}); restore them, or delete {previous} to write a report "
                "without them"
            )
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / f"{exp.name}.json", data)
    notes = out / f"{exp.name}.notes.md"
    extra = "\n" + notes.read_text().strip("\n") + "\n" if notes.exists() else ""
    text = (markdown(data) + extra).encode()
    atomic_write_bytes(out / f"{exp.name}.md", lambda f: f.write(text))
    if exp.figure is not None:
        from madrl_fast.experiments.plots import FIGURES

        FIGURES[exp.figure](out, exp, data, out / f"{exp.name}.png")
    return data
