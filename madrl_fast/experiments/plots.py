"""The figures' PNGs, in the style of the paper's (Fig. 2 bars, Fig. 3 and Fig. 4 curves)."""

from __future__ import annotations

import io
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from madrl_fast.experiments import archive
from madrl_fast.experiments.definitions import SCHEMES, TASK_NAMES, Experiment
from madrl_fast.runner.files import atomic_write_bytes


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")  # files only
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    data = io.BytesIO()
    fig.savefig(data, format="png", dpi=100)
    _pyplot().close(fig)
    atomic_write_bytes(path, lambda f: f.write(data.getvalue()))


def fig2(out: Path, exp: Experiment, data: dict[str, Any], path: Path) -> None:
    """One panel per task: normalised return (minus the random policy's) per scheme, one bar per
    policy with its standard error; the heuristic, normalised the same way, dashed."""
    plt = _pyplot()
    tasks = list(dict.fromkeys(g["labels"]["task"] for g in data["groups"]))
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        groups = [g for g in data["groups"] if g["labels"]["task"] == task]
        policies = list(dict.fromkeys(g["labels"]["policy"] for g in groups))
        width = 0.8 / len(policies)
        for j, policy in enumerate(policies):
            xs, ys, es = [], [], []
            for i, scheme in enumerate(SCHEMES):
                match = [
                    g
                    for g in groups
                    if g["labels"]["scheme"] == scheme and g["labels"]["policy"] == policy
                ]
                if match and match[0]["policy"] and match[0]["random"]:
                    g = match[0]
                    xs.append(i + (j - (len(policies) - 1) / 2) * width)
                    ys.append(g["policy"]["mean"] - g["random"]["mean"])
                    es.append(g["policy"]["stderr"] or 0.0)
            ax.bar(xs, ys, width, yerr=es, capsize=3, label=policy.upper())
        heuristic = [g for g in groups if g["heuristic"] and g["random"]]
        if heuristic:
            g = heuristic[0]
            ax.axhline(g["heuristic"]["mean"] - g["random"]["mean"], ls="--", c="k", lw=1,
                       label="heuristic")  # fmt: skip
        ax.set_xticks(range(len(SCHEMES)), [s.capitalize() for s in SCHEMES])
        ax.set_title(TASK_NAMES.get(task, task))
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("normalised return (minus random)")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def _curves(
    out: Path, data: dict[str, Any], x_field: str
) -> dict[tuple, tuple[np.ndarray, np.ndarray]]:
    """Per group: the training episodes' mean global return per iteration, averaged over the
    finished seeds (up to the shortest seed's length), against ``x_field``; from the cells'
    records (:mod:`madrl_fast.experiments.archive`)."""
    curves = {}
    for g in data["groups"]:
        runs = [(archive.load(out, s["key"]) or {}).get("curve") for s in g["seeds"]]
        runs = [r for r in runs if r and r["iteration"]]
        if not runs:
            continue
        n = min(len(r["iteration"]) for r in runs)
        x = np.array(runs[0][x_field][:n], float)
        y = np.array([[np.nan if v is None else v for v in r["global_return"][:n]] for r in runs])
        with warnings.catch_warnings():  # an iteration where no seed ended an episode: NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            curves[tuple(g["labels"].items())] = (x, np.nanmean(y, axis=0))
    return curves


def _curve_panels(
    out: Path, data: dict[str, Any], path: Path, x_field: str, x_label: str, line_label: str
) -> None:
    plt = _pyplot()
    curves = _curves(out, data, x_field)
    tasks = list(dict.fromkeys(g["labels"]["task"] for g in data["groups"]))
    fig, axes = plt.subplots(1, len(tasks), figsize=(5.5 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        heuristic = None
        for g in data["groups"]:
            if g["labels"]["task"] != task:
                continue
            key = tuple(g["labels"].items())
            if key in curves:
                x, y = curves[key]
                ok = np.isfinite(y)
                ax.plot(x[ok], y[ok], lw=1.2, label=g["labels"][line_label])
            heuristic = heuristic or g["heuristic"]
        if heuristic:
            ax.axhline(heuristic["mean"], ls="--", c="k", lw=1, label="heuristic")
        ax.set_title(TASK_NAMES.get(task, task))
        ax.set_xlabel(x_label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("mean global return (training episodes)")
    fig.tight_layout()
    _save(fig, path)


def fig3(out: Path, exp: Experiment, data: dict[str, Any], path: Path) -> None:
    """Training curves against wall time, one line per learner, one panel per task."""
    _curve_panels(out, data, path, "wall_time_s", "wall time (s)", "method")


def fig4(out: Path, exp: Experiment, data: dict[str, Any], path: Path) -> None:
    """Return against iteration on the large Pursuit task, one line per policy."""
    _curve_panels(out, data, path, "iteration", "iteration", "policy")


def fig6(out: Path, exp: Experiment, data: dict[str, Any], path: Path) -> None:
    """Return against the number of walkers, one line per method, standard-error bars."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for method in dict.fromkeys(p["method"] for p in data.get("points", [])):
        pts = [p for p in data["points"] if p["method"] == method]
        ax.errorbar(
            [p["n_walkers"] for p in pts],
            [p["mean"] for p in pts],
            yerr=[p["stderr"] or 0.0 for p in pts],
            marker="o",
            capsize=3,
            label="PS-TRPO, one policy per n" if method == "fixed n" else f"PS-TRPO, {method}",
        )
    ax.set_xlabel("number of walkers")
    ax.set_ylabel("mean global return")
    ax.set_title("Multi-Walker")
    ax.grid(alpha=0.3)
    if data.get("points"):  # nothing finished yet: an empty frame
        ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


FIGURES: dict[str, Callable[[Path, Experiment, dict[str, Any], Path], None]] = {
    "fig2": fig2,
    "fig3": fig3,
    "fig4": fig4,
    "fig6": fig6,
}
