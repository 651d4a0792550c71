"""Re-evaluate the heuristic and random columns of finished cells (``--refresh-baselines``).

A cell's ``eval.json`` holds the trained policy's returns and, played on the same seeded
episodes, the task's heuristic and a random policy.  When a heuristic changes (the Multi-Walker
gait did), cells finished before the change carry the old controller's column, and one table
shows two heuristics for one task.  ``refresh(directory)`` plays the current heuristic and the
random policy again on exactly the cell's evaluation episodes (its recorded seed and episode
count, the env count ``evaluate_learner`` used) and rewrites those two entries and
``normalised_return``; the trained policy's numbers are left as they are (they need no rerun:
its checkpoint has not changed).  What was refreshed, and when, is recorded under
``"baselines_refreshed"``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from madrl_fast.evaluate import MAX_EVAL_ENVS, evaluate_baselines
from madrl_fast.runner.files import write_json
from madrl_fast.runner.loop import read_run_configs


def refresh(directory: str | Path) -> dict[str, Any]:
    """Replays the heuristic and random policy of the finished run in ``directory`` on its
    evaluation episodes and rewrites its ``eval.json`` (atomically); returns the new content.

    Raises ``FileNotFoundError`` when the run has no ``eval.json`` (it has not finished) and
    ``ValueError`` when that file lacks the seed or episode count it was played with."""
    directory = Path(directory)
    path = directory / "eval.json"
    if not path.exists():
        raise FileNotFoundError(f"{directory}: no eval.json (the run has not finished)")
    result = json.loads(path.read_text())
    seed, episodes = result.get("seed"), result.get("episodes")
    if not isinstance(seed, int) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"{path}: expected an integer 'seed' and a positive 'episodes'")
    run, _ = read_run_configs(directory)
    with run.make_env(min(episodes, MAX_EVAL_ENVS)) as env:
        replayed = evaluate_baselines(env, episodes, seed)
    heuristic, random = replayed["heuristic"], replayed["random"]
    old = {name: (result.get(name) or {}).get("mean_return") for name in ("heuristic", "random")}
    result["heuristic"], result["random"] = heuristic, random
    result["normalised_return"] = result["mean_return"] - random["mean_return"]
    result["baselines_refreshed"] = {
        "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "previous_heuristic_mean": old["heuristic"],
        "previous_random_mean": old["random"],
    }
    write_json(path, result)
    return result
