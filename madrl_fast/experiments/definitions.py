"""The paper's experiments as grids of cells, with the numbers the paper reports (spec 5.8).

Each experiment is a function ``(seeds, budget_minutes) -> Experiment``; ``budget_minutes``
None means each task's budget from ``cells.TASK_BUDGETS``.  A cell whose learner is not built
yet is not run: the experiment lists it under ``missing`` and the report says so.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from madrl_fast import registry
from madrl_fast.algos.base import ALGOS, learner_class
from madrl_fast.experiments.cells import TASK_BUDGETS, Cell

TASKS = ("pursuit", "waterworld", "multiwalker", "multiant")
TASK_NAMES = {
    "pursuit": "Pursuit",
    "waterworld": "Waterworld",
    "multiwalker": "Multi-Walker",
    "multiant": "Multi-Ant",
}

# Spec 5.8, Table 2: PS-TRPO trained on the global vs the local reward.
PAPER_TABLE2 = {
    ("pursuit", "global"): 8.1,
    ("pursuit", "local"): 12.1,
    ("waterworld", "global"): -1.4,
    ("waterworld", "local"): 14.3,
    ("multiwalker", "global"): -23.3,
    ("multiwalker", "local"): 29.9,
    ("multiant", "global"): 475.2,
    ("multiant", "local"): 488.1,
}

# Spec 5.8, Table 4: (mean, standard deviation as printed) over 50 runs; None: not reported.
PAPER_TABLE4: dict[tuple[str, str], tuple[float, float] | None] = {
    ("pursuit", "PS-DQN/DDPG"): (10.1, 6.3),
    ("pursuit", "PS-A3C"): (25.5, 5.4),
    ("pursuit", "PS-TRPO"): (17.4, 4.9),
    ("waterworld", "PS-DQN/DDPG"): None,
    ("waterworld", "PS-A3C"): (10.1, 5.7),
    ("waterworld", "PS-TRPO"): (49.1, 5.7),
    ("multiwalker", "PS-DQN/DDPG"): (-8.3, 3.2),
    ("multiwalker", "PS-A3C"): (12.4, 6.1),
    ("multiwalker", "PS-TRPO"): (58.0, 4.2),
    ("multiant", "PS-DQN/DDPG"): (307.2, 13.8),
    ("multiant", "PS-A3C"): (483.4, 3.4),
    ("multiant", "PS-TRPO"): (488.1, 1.3),
}

SCHEMES = ("centralized", "concurrent", "shared")


@dataclass
class Experiment:
    name: str
    title: str
    cells: list[Cell]
    missing: list[str] = field(default_factory=list)
    """Cells not run, one line each saying why (a learner not built yet, or options the
    learner refuses)."""
    figure: str | None = None
    """Which figure writer draws it (``plots.FIGURES``), None for a table."""
    command: str | None = None
    """The experiments command that ran it (set by the CLI; shown in the report)."""


def _budget(task: str, budget: float | None) -> float:
    return TASK_BUDGETS[task] if budget is None else budget


def _cells(
    task: str,
    algo: str,
    seeds: int,
    budget: float | None,
    options: tuple[tuple[str, Any], ...],
    labels: dict[str, str],
    eval_episodes: int | None = None,
    tag: str | None = None,
) -> list[Cell]:
    extra: dict[str, Any] = {"tag": tag}
    if eval_episodes is not None:
        extra["eval_episodes"] = eval_episodes
    return [
        Cell(task, algo, seed, _budget(task, budget), options, tuple(labels.items()), **extra)
        for seed in range(seeds)
    ]


def table2(seeds: int, budget: float | None) -> Experiment:
    cells = []
    for task in TASKS:
        for reward in ("global", "local"):
            labels = {"task": task, "reward": reward}
            cells += _cells(task, "trpo", seeds, budget, (("reward", reward),), labels)
    return Experiment("table2", "Table 2: PS-TRPO, global vs local training reward", cells)


TABLE4_METHODS = (
    # (method as the paper names it, algo per task)
    ("PS-DQN/DDPG", {"pursuit": "dqn", "waterworld": "ddpg", "multiwalker": "ddpg",
                     "multiant": "ddpg"}),
    ("PS-A3C", dict.fromkeys(TASKS, "a3c")),
    ("PS-TRPO", dict.fromkeys(TASKS, "trpo")),
)  # fmt: skip


# The off-policy learners are evaluated greedy / noise-free (their exploring actor is for
# collection); the on-policy ones sample their policy, as REF evaluates.
TABLE4_OPTIONS: dict[str, tuple[tuple[str, Any], ...]] = {
    "dqn": (("eval_deterministic", True),),
    "ddpg": (("eval_deterministic", True),),
}
# PS-A3C's reward scale where returns of hundreds are out of its value head's reach at its
# learning rate (README, PS-A3C).
TABLE4_TASK_OPTIONS: dict[tuple[str, str], tuple[tuple[str, Any], ...]] = {
    ("a3c", "multiwalker"): (("reward_scale", 0.1),),
    ("a3c", "multiant"): (("reward_scale", 0.01),),
}


def table4_options(algo: str, task: str) -> tuple[tuple[str, Any], ...]:
    return TABLE4_OPTIONS.get(algo, ()) + TABLE4_TASK_OPTIONS.get((algo, task), ())


def table4(seeds: int, budget: float | None) -> Experiment:
    cells, missing = [], []
    for task in TASKS:
        for method, algos in TABLE4_METHODS:
            algo = algos[task]
            if algo not in ALGOS:
                missing.append(f"{task} {method}: learner {algo!r} not built yet")
                continue
            labels = {"task": task, "method": method}
            cells += _cells(task, algo, seeds, budget, table4_options(algo, task), labels)
    return Experiment("table4", "Table 4: parameter-sharing learners", cells, missing)


def _policies(task: str) -> list[tuple[str, tuple[tuple[str, Any], ...]]]:
    out = [("mlp", ()), ("gru", ())]
    if task == "pursuit":  # the CNN reads the image layout of Pursuit's observation
        out.append(("cnn", (("env_option", "obs_layout=image_xy"),)))
    return out


def unsupported(algo: str, options: tuple[tuple[str, Any], ...]) -> str | None:
    """Why the learner's config refuses these options (None when it takes them)."""
    config_class = learner_class(algo).config_class
    names = {f.name for f in dataclasses.fields(config_class)}
    try:
        config_class(**{k: v for k, v in options if k in names})
    except ValueError as e:
        return str(e)
    return None


def fig2(seeds: int, budget: float | None) -> Experiment:
    cells, missing = [], []
    for task in TASKS:
        for scheme in SCHEMES:
            for policy, env_options in _policies(task):
                options = (("scheme", scheme), ("policy", policy), *env_options)
                reason = unsupported("trpo", options)
                if reason is not None:
                    missing.append(f"{task} {scheme} {policy}: {reason}")
                    continue
                labels = {"task": task, "scheme": scheme, "policy": policy}
                cells += _cells(task, "trpo", seeds, budget, options, labels)
    return Experiment(
        "fig2",
        "Fig. 2: TRPO training schemes x policy architectures",
        cells,
        missing,
        figure="fig2",
    )


FIG3_PAIRS = (("pursuit", ("trpo", "dqn")), ("multiwalker", ("trpo", "ddpg")))


def fig3(seeds: int, budget: float | None) -> Experiment:
    """Training curves of the Table 4 runs (the same run directories)."""
    names = {algos[task]: method for method, algos in TABLE4_METHODS for task in TASKS}
    cells, missing = [], []
    for task, algos in FIG3_PAIRS:
        for algo in algos:
            method = "PS-TRPO" if algo == "trpo" else names[algo]
            if algo not in ALGOS:
                missing.append(f"{task} {method}: learner {algo!r} not built yet")
                continue
            labels = {"task": task, "method": method}
            cells += _cells(task, algo, seeds, budget, table4_options(algo, task), labels)
    return Experiment(
        "fig3", "Fig. 3: PS-TRPO against PS-DQN / PS-DDPG", cells, missing, figure="fig3"
    )


def large_pursuit_options() -> tuple[tuple[str, Any], ...]:
    """The paper's large Pursuit task (128x128, 200 pursuers, 200 evaders, obs_range 21, 16
    pursuers needed on the evader's cell), from the registry's bench entry."""
    large = registry.task("pursuit").bench.large_config
    return tuple(("env_option", f"{k}={v}") for k, v in large.items())


# Fig. 4's envs per run: a batch of 24 000 agent-steps is 120 steps of one 200-pursuer env, so
# with the default 16 envs an iteration steps each env 7.5 times and an episode (500 steps) ends
# once every ~63 iterations: a 20-minute run's training curve would have one or two points.
# With 2 envs one ends every ~8 iterations, at the 16 envs' throughput (3 100 agent-steps/s
# both, MLP policy; 1 env: 2 000).
FIG4_NUM_ENVS = 2


def fig4(seeds: int, budget: float | None) -> Experiment:
    cells = []
    for policy, env_options in _policies("pursuit"):
        options = (("policy", policy), ("num_envs", FIG4_NUM_ENVS), *large_pursuit_options())
        options += env_options
        labels = {"task": "pursuit-large", "policy": policy}
        tag = f"large-{policy}-num_envs-{FIG4_NUM_ENVS}"
        cells += _cells("pursuit", "trpo", seeds, budget, options, labels, tag=tag)
    return Experiment(
        "fig4", "Fig. 4: the large Pursuit task, MLP / GRU / CNN", cells, figure="fig4"
    )


TABLE3_BUDGET = 5.0  # minutes: the 5x5 problem is tiny
TABLE3_EPISODES = 100  # the paper's 100 simulations


def table3(seeds: int, budget: float | None) -> Experiment:
    """PS-TRPO on the 5x5 problem against the exact planner (``madrl_fast.planning``; the
    report runs the planner once and keeps its result in ``OUT/table3_planner.json``)."""
    from madrl_fast.planning import SMALL_PROBLEM

    options = tuple(("env_option", f"{k}={v}") for k, v in SMALL_PROBLEM.items() if k != "preset")
    options = (("preset", SMALL_PROBLEM["preset"]), *options)
    labels = {"task": "pursuit-5x5", "method": "PS-TRPO"}
    cells = _cells(
        "pursuit",
        "trpo",
        seeds,
        TABLE3_BUDGET if budget is None else budget,
        options,
        labels,
        eval_episodes=TABLE3_EPISODES,
        tag="small5x5",
    )
    return Experiment("table3", "Table 3: PS-TRPO against an exact planner, 5x5 Pursuit", cells)


FIG6_WALKERS = (2, 4, 6, 8, 10)
FIG6_CURRICULUM = "n_walkers=2:10"
FIG6_FAST_TRIALS = 5


def fig6(seeds: int, budget: float | None) -> Experiment:
    """The scaling study: PS-TRPO trained at each fixed walker count against a curriculum
    policy (lessons 2..10 walkers) evaluated at every count, each cell with the same budget:
    the paper's curriculum, and one whose shift rule runs more often."""
    cells = []
    for n in FIG6_WALKERS:
        options = (("env_option", f"n_walkers={n}"),)
        labels = {"task": "multiwalker", "method": "PS-TRPO, fixed n", "n_walkers": str(n)}
        cells += _cells("multiwalker", "trpo", seeds, budget, options, labels)
    options = (("curriculum", FIG6_CURRICULUM),)
    labels = {"task": "multiwalker", "method": "PS-TRPO, curriculum", "n_walkers": "2-10"}
    cells += _cells("multiwalker", "trpo", seeds, budget, options, labels, tag="curriculum")
    # The paper's 20 trials a round apply the shift rule once in a 30-minute budget (about 330
    # iterations, 33 trials of 10), so its curriculum barely leaves the first lesson; this one
    # applies it every FIG6_FAST_TRIALS trials, to see what a curriculum that moves does.
    options += (("trials_per_round", FIG6_FAST_TRIALS),)
    labels = {**labels, "method": f"PS-TRPO, curriculum, {FIG6_FAST_TRIALS} trials a round"}
    tag = f"curriculum-{FIG6_FAST_TRIALS}trials"
    cells += _cells("multiwalker", "trpo", seeds, budget, options, labels, tag=tag)
    missing = [
        "multiwalker concurrent/centralized at fixed n: not in this grid (three times its CPU "
        "time); Fig. 2's grid has them at the default count"
    ]
    return Experiment(
        "fig6", "Fig. 6: Multi-Walker return against the number of walkers", cells, missing,
        figure="fig6",
    )  # fmt: skip


EXPERIMENTS: dict[str, Callable[[int, float | None], Experiment]] = {
    "table2": table2,
    "table3": table3,
    "table4": table4,
    "fig2": fig2,
    "fig3": fig3,
    "fig4": fig4,
    "fig6": fig6,
}
