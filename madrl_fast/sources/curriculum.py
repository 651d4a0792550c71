"""``CurriculumSource``: batches from the lesson the curriculum picks (paper Algorithm 2).

One ``LocalSource`` per lesson, each over its own vector env built on first use and kept alive
(never rebuilt between trials), each with its own actor over the one shared policy (a recurrent
carry has the lesson's agent count).  A trial is ``iterations_per_trial`` batches from one
lesson; after it the current policy is evaluated on that lesson (``eval_episodes`` complete
episodes on evaluation envs of its own, seeded from the run's seed and the trial number, with
torch's generator forked so that training draws are not disturbed) and the score goes to the
schedule (``curriculum.DirichletSchedule``); every ``trials_per_round`` trials the schedule's
shift rule runs.  ``finished`` turns True when the stop rule passes; the runner then stops.

Cost of the evaluation: each of its E envs plays its first ``ceil(episodes / E)`` episodes, so
it lasts as long as the longest of them (a Multi-Walker episode that does not fall runs 500
steps, most untrained ones fall within 150), and an env that is done would go on stepping
until then.  The E envs are therefore split into up to ``EVAL_GROUPS`` vector envs (envs
``lo…hi-1`` of the E, ``first_env=lo``: the same random streams as one E-wide env) and a group
whose envs are all done stops stepping.  The policy still acts on all E rows every step (the
done ones on their last observation), so its draws, and the score, are those of the one E-wide
env bit for bit (``tests/test_curriculum.py``); only the wasted env steps go.  A task whose env
does not key its streams by env index (no ``first_env``) is evaluated as one env.

The score of an evaluation is REF's: the mean undiscounted episode return under the training
reward, averaged over agents (spec 5.7), which is what the paper's thresholds are in.

The batch size in agent-steps stays the learner's in every lesson: a lesson with ``A`` agents
collects ``ceil(steps * A0 / A)`` steps, where ``steps`` is what the learner asks for on the
run's own env (``A0`` agents).  Everything (schedule, counters, every lesson source's replay
log) is in ``state_dict``, so a resumed curriculum continues bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from madrl_fast.curriculum import DirichletSchedule, lesson_name
from madrl_fast.seeding import CURRICULUM_EVAL_KEY, CURRICULUM_TRAIN_KEY, seed_for
from madrl_fast.sources.local import LocalSource

MAX_EVAL_ENVS = 64
# Vector envs an evaluation's envs are split into: more groups stop more of the done envs'
# steps, but each costs one env call a step while all are running (module docstring).
EVAL_GROUPS = 4


def evaluate_score(envs: Any, actor: Any, episodes: int, seed: int) -> float:
    """Mean over ``episodes`` complete episodes of the per-agent return (training reward),
    averaged over agents; each of the E envs plays its first ``ceil(episodes / E)`` episodes.

    ``envs``: one vector env, or a list of them that together are the E envs (group k holds
    envs ``lo_k…``, made with ``first_env=lo_k``); every one is reset with ``seed``.  A group
    stops stepping once its envs have played their episodes; the actor keeps acting on all E
    rows, so the result does not depend on the split."""
    groups = list(envs) if isinstance(envs, list | tuple) else [envs]
    bounds = np.cumsum([0] + [g.num_envs for g in groups])
    num_envs = int(bounds[-1])
    rounds = math.ceil(episodes / num_envs)
    returns = np.zeros((rounds, num_envs))
    counts = np.zeros(num_envs, np.int64)
    obs = np.concatenate([g.reset(seed=seed)[0] for g in groups])
    actor.reset(None)
    running = list(range(len(groups)))
    while running:
        actions = actor(obs)
        done = np.zeros(num_envs, bool)
        for k in running:
            lo, hi = bounds[k], bounds[k + 1]
            obs[lo:hi], _, _, _, info = groups[k].step(actions[lo:hi])
            ended = info["_episode"]
            if ended.any():
                per_agent = info["episode"]["return"].mean(axis=1)
                for e in np.flatnonzero(ended & (counts[lo:hi] < rounds)):
                    returns[counts[lo + e], lo + e] = per_agent[e]
                    counts[lo + e] += 1
                done[lo:hi] = ended
        if done.any():
            actor.reset(done)
        running = [k for k in running if counts[bounds[k] : bounds[k + 1]].min() < rounds]
    return float(returns.reshape(-1)[:episodes].mean())


def eval_groups(num_envs: int, groups: int = EVAL_GROUPS) -> list[tuple[int, int]]:
    """``(first_env, num_envs)`` of each group: ``num_envs`` split into ``groups`` contiguous
    parts (or fewer, none empty) as even as possible."""
    groups = max(1, min(groups, num_envs))
    edges = [round(i * num_envs / groups) for i in range(groups + 1)]
    return [(lo, hi - lo) for lo, hi in zip(edges, edges[1:], strict=False)]


class CurriculumSource:
    """The ``SampleSource`` of a curriculum run (see the module docstring).

    ``make_env(lesson_options, num_envs, seed)`` builds a vector env of a lesson;
    ``make_actor()`` a new actor over the learner's current policy."""

    def __init__(
        self,
        lessons: list[dict[str, int]],
        make_env: Callable[[dict[str, int], int, int], Any],
        make_actor: Callable[[], Any],
        schedule: DirichletSchedule,
        *,
        num_envs: int,
        seed: int,
        reset_every: int,
        base_agents: int,
        iterations_per_trial: int,
        trials_per_round: int,
        eval_episodes: int,
        owned_env: Any = None,
        eval_groups: int = EVAL_GROUPS,
    ) -> None:
        self.lessons = lessons
        self.make_env, self.make_actor = make_env, make_actor
        self.schedule = schedule
        self.num_envs, self.seed, self.reset_every = num_envs, seed, reset_every
        self.base_agents = base_agents
        self.iterations_per_trial = iterations_per_trial
        self.trials_per_round = trials_per_round
        self.eval_episodes = eval_episodes
        self.eval_groups = eval_groups  # a cost setting only: the scores do not depend on it
        self.owned_env = owned_env  # closed with the source (the run's env, kept for its spaces)
        self.sources: dict[int, LocalSource] = {}
        self.eval_envs: dict[int, list[Any]] = {}  # lesson -> its evaluation envs (groups)
        self.lesson: int | None = None  # the current trial's lesson
        self.trial_iterations = 0  # batches of the current trial so far
        self.trials = 0  # trials finished (evaluated)
        self.last_score = math.nan
        self.n_agents = base_agents
        names = [lesson_name(x) for x in lessons]
        self.metric_fields = (
            ("lesson", "lesson_agents", "curriculum_round", "big_weight_lesson")
            + ("last_trial_score", "curriculum")
            + tuple(f"score/{n}" for n in names)
            + tuple(f"alpha/{n}" for n in names)
        )
        # What the progress bar and lines show: the lesson, and "alpha | scores" compactly.
        self.progress_fields = ("lesson", "curriculum")

    # -- the protocol ----------------------------------------------------------------------

    def bind(self, actor: Any) -> None:
        """Unused: every lesson gets its own actor from ``make_actor``."""

    @property
    def finished(self) -> bool:
        return self.schedule.finished

    def _source(self, lesson: int) -> LocalSource:
        if lesson not in self.sources:
            env = self.make_env(self.lessons[lesson], self.num_envs, self._env_seed(lesson))
            source = LocalSource(env, self._env_seed(lesson), self.reset_every)
            source.bind(self.make_actor())
            self.sources[lesson] = source
        return self.sources[lesson]

    def _env_seed(self, lesson: int) -> int:
        return seed_for(self.seed, CURRICULUM_TRAIN_KEY, lesson)

    def _eval_envs(self, lesson: int) -> list[Any]:
        """The lesson's evaluation envs: ``min(eval_episodes, MAX_EVAL_ENVS)`` envs in groups
        (``eval_groups``), or one env where the task has no ``first_env``."""
        n, options = min(self.eval_episodes, MAX_EVAL_ENVS), self.lessons[lesson]
        seed = self._env_seed(lesson)
        parts = eval_groups(n, self.eval_groups)
        first = self.make_env(options, parts[0][1], seed)
        if len(parts) == 1 or getattr(first, "first_env", None) != 0:
            if len(parts) == 1:
                return [first]
            first.close()  # its envs' streams do not follow their index: one E-wide env
            return [self.make_env(options, n, seed)]
        rest = [self.make_env({**options, "first_env": lo}, size, seed) for lo, size in parts[1:]]
        return [first, *rest]

    def _finish_trial(self) -> None:
        """Evaluates the trial's lesson with the current policy; the round's end if due."""
        lesson = self.lesson
        assert lesson is not None
        if lesson not in self.eval_envs:
            self.eval_envs[lesson] = self._eval_envs(lesson)
        seed = seed_for(self.seed, CURRICULUM_EVAL_KEY, self.trials)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed % 2**63)
            self.last_score = evaluate_score(
                self.eval_envs[lesson], self.make_actor(), self.eval_episodes, seed
            )
        self.schedule.record(lesson, self.last_score)
        self.trials += 1
        self.trial_iterations = 0
        self.lesson = None
        if self.trials % self.trials_per_round == 0:
            self.schedule.end_round()

    def collect(self, steps: int) -> Any:
        if self.lesson is not None and self.trial_iterations >= self.iterations_per_trial:
            self._finish_trial()
        if self.lesson is None:
            self.lesson = self.schedule.sample()
        source = self._source(self.lesson)
        self.n_agents = source.n_agents
        lesson_steps = math.ceil(steps * self.base_agents / source.n_agents)
        batch = source.collect(lesson_steps)
        self.trial_iterations += 1
        batch.source_metrics = self._row(source.n_agents)
        return batch

    def _row(self, n_agents: int) -> dict[str, Any]:
        s = self.schedule
        row: dict[str, Any] = {
            "lesson": self.lesson,
            "lesson_agents": n_agents,
            "curriculum_round": s.rounds,
            "big_weight_lesson": s.current,
            "last_trial_score": self.last_score,
            "curriculum": "alpha "
            + "/".join(f"{a:g}" for a in s.alpha)
            + " scores "
            + "/".join("-" if not np.isfinite(x) else f"{x:.1f}" for x in s.scores()),
        }
        for lesson, score, alpha in zip(self.lessons, s.scores(), s.alpha, strict=True):
            row[f"score/{lesson_name(lesson)}"] = float(score)
            row[f"alpha/{lesson_name(lesson)}"] = float(alpha)
        return row

    def state_dict(self) -> dict[str, Any]:
        return {
            "schedule": self.schedule.state_dict(),
            "lesson": self.lesson,
            "trial_iterations": self.trial_iterations,
            "trials": self.trials,
            "last_score": self.last_score,
            "sources": {str(k): s.state_dict() for k, s in self.sources.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.schedule.load_state_dict(state["schedule"])
        self.lesson = state["lesson"]
        self.trial_iterations = int(state["trial_iterations"])
        self.trials = int(state["trials"])
        self.last_score = float(state["last_score"])
        for key, source_state in state["sources"].items():
            self._source(int(key)).load_state_dict(source_state)

    def close(self) -> None:
        for source in self.sources.values():
            source.close()
        for envs in self.eval_envs.values():
            for env in envs:
                env.close()
        self.sources, self.eval_envs = {}, {}
        if self.owned_env is not None:
            self.owned_env.close()
            self.owned_env = None
