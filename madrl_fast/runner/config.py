"""``RunConfig``: the settings of a training run that no learner owns.

The task and its envs, seeding, the iteration count and time budget, the run directory and
resume, logging, checkpoints and the final evaluation.  The learner's own settings are its
config dataclass (``algos.trpo.TRPOConfig``, ...); the CLI shows both, grouped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import madrl_fast as mf
from madrl_fast import registry
from madrl_fast.algos.base import ALGOS, is_int

DEFAULT_ITERATIONS = 100  # without a time budget or an explicit count
AUTO_RESET_EPISODES = 10  # env_reset_every=0: reset after about this many max_cycles of steps


@dataclass
class RunConfig:
    """Run settings shared by every learner (defaults: the paper's Pursuit experiment)."""

    algo: str = "trpo"
    """Learner: a key of madrl_fast.algos.base.ALGOS."""
    env: str = "pursuit"
    """Task id, a key of madrl_fast.registry.TASKS."""
    preset: str | None = None
    """Env preset ("paper", "pettingzoo"); None = the env's default (paper)."""
    env_options: dict[str, Any] = field(default_factory=dict)
    """Env config overrides (CLI: repeated --env-option KEY=VALUE, VALUE read by literal_eval)."""
    num_envs: int = 16
    """Envs stepped in parallel."""
    num_threads: int = 1
    """Threads the env kernel splits the envs over."""
    torch_threads: int = 1
    """torch intra-op threads for the run (0 = torch's default). One thread is the default: for
    these small networks, thread hand-offs cost more than they save (README, "Threads")."""
    reward: Literal["local", "global"] = "local"
    """Training reward: the env's local_ratio 1 (local, REF) or 0 (team mean)."""
    seed: int = 0
    """Seeds the networks' initialisation, action sampling and env resets."""
    iterations: int | None = None
    """Learner iterations in total (a resumed run continues up to this count); None = 100, or
    no limit when a time budget is given."""
    env_reset_every: int = 0
    """Iterations between seeded resets of all envs (episodes in flight are cut); 0 = auto."""
    run_dir: str | None = None
    """Run directory; None = runs/<env>-seed<seed>-<timestamp>."""
    time_budget_minutes: float | None = None
    """Stop before an iteration that would end past this budget, then checkpoint + evaluate."""
    budget_clock: Literal["wall", "cpu"] = "wall"
    """What the time budget counts: wall time, or the CPU time of this run's processes (with
    PS-A3C's worker processes), so a run sharing its cores with other jobs trains as much as on
    cores of its own (the experiment grids use "cpu"; not with the Ray backend).  Fixed at the
    run's start: a resumed run keeps its clock."""
    eval_episodes: int = 50
    """Episodes of the final evaluation (spec 5.8: 50 runs)."""
    eval_deterministic: bool = False
    """Evaluate the policy's mode instead of sampling (REF evaluates stochastically)."""
    log_every: int = 10
    """With progress "lines": one line every this many iterations (returns averaged over the
    episodes that ended in them)."""
    progress: Literal["auto", "bar", "lines", "off"] = "auto"
    """Progress output: a tqdm bar on stderr, lines on stdout, or nothing; "auto" = the bar on
    a terminal, lines otherwise."""
    checkpoint_every: int = 1
    """Write checkpoint.pt every this many iterations (and always at the end)."""
    resume: str | None = None
    """Continue the run in this directory (its config.json wins, except run-control fields)."""
    backend: Literal["local", "ray"] = "local"
    """Where the envs step: in this process, or on Ray workers (num_workers Ray actors with
    num_envs / num_workers envs each; pip install -e ".[ray]")."""
    num_workers: int = 2
    """backend ray: rollout workers (Ray actors, one CPU each); num_envs must be a multiple."""
    ray_address: str | None = None
    """backend ray: the cluster to join ("auto": the one `ray start` runs on this machine, or
    HOST:6379 of its head); None = start a local Ray instance sized to this machine."""
    ray_sampling: Literal["exact", "independent"] = "exact"
    """backend ray: "exact" plays each worker's envs inside a batch as wide as the run's, so the
    run is bit-for-bit the local one (inference cost num_envs per worker); "independent" plays
    only its own envs with its own seeded draws (cost num_envs / num_workers; many workers)."""
    curriculum: str | None = None
    """Train on the curriculum over agent counts (paper Algorithm 2) with these lessons:
    KEY=a:b (inclusive range) or KEY=a,b,c, several keys varied together separated by ';' (e.g.
    n_walkers=2:10, or 'n_pursuers=4,6,8;n_evaders=15,22,30'). Shared scheme only."""
    lesson_threshold: float | None = None
    """Curriculum: the big weight moves to the next lesson when its score passes this (mean
    per-agent return); None = the paper's (multiwalker 10, multiant 200; other tasks need it)."""
    stop_threshold: float | None = None
    """Curriculum: stop when every lesson's score passes this; None = the paper's (multiwalker
    20, multiant 450; other tasks need it)."""
    trials_per_round: int | None = None
    """Curriculum: trials between two applications of the shift rule; None = the paper's
    (multiwalker 20, multiant 1; 20 elsewhere)."""
    iterations_per_trial: int = 10
    """Curriculum: learner iterations on a sampled lesson before it is evaluated (REF's README
    example uses 200, sized for REF's slower iterations)."""
    curriculum_eval_episodes: int | None = None
    """Curriculum: episodes of each trial's evaluation; None = the paper's 20."""
    curriculum_ref_stop: bool = False
    """Curriculum: REF's stop rule (a running minimum over rounds, which in effect never
    stops) instead of the current minimum over lessons."""

    def __post_init__(self) -> None:
        self.env_options = dict(self.env_options)
        if isinstance(self.progress, bool):  # progress=True/False: a bar, or plain lines
            self.progress = "bar" if self.progress else "lines"
        positive = ("num_envs", "num_threads", "eval_episodes", "log_every")
        positive += ("checkpoint_every",)
        checks = {n: is_int(getattr(self, n)) and getattr(self, n) >= 1 for n in positive}
        checks |= {
            "seed": is_int(self.seed) and 0 <= self.seed < 2**63,
            "env_reset_every": is_int(self.env_reset_every) and self.env_reset_every >= 0,
            "torch_threads": is_int(self.torch_threads) and self.torch_threads >= 0,
            "reward": self.reward in ("local", "global"),
            "iterations": self.iterations is None
            or (is_int(self.iterations) and self.iterations >= 1),
            "progress": self.progress in ("auto", "bar", "lines", "off"),
            "time_budget_minutes": self.time_budget_minutes is None or self.time_budget_minutes > 0,
            "budget_clock": self.budget_clock in ("wall", "cpu"),
            "backend": self.backend in ("local", "ray"),
            "num_workers": is_int(self.num_workers) and self.num_workers >= 1,
            "ray_sampling": self.ray_sampling in ("exact", "independent"),
            "ray_address": self.ray_address is None or isinstance(self.ray_address, str),
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"RunConfig.{name}: invalid value {getattr(self, name)!r}")
        if self.env not in registry.TASKS:
            raise ValueError(f"RunConfig.env: unknown task {self.env!r}; {mf.tasks()}")
        if self.algo not in ALGOS:
            raise ValueError(f"RunConfig.algo: unknown learner {self.algo!r}; {sorted(ALGOS)}")
        if self.backend == "ray" and self.budget_clock == "cpu":
            raise ValueError(
                "RunConfig.budget_clock: 'cpu' counts this machine's processes, not Ray's "
                "workers; use budget_clock 'wall' with --backend ray"
            )
        if self.backend == "ray" and self.num_envs % self.num_workers:
            raise ValueError(
                f"RunConfig.num_envs: {self.num_envs} envs do not split over {self.num_workers} "
                "Ray workers (num_envs must be a multiple of num_workers)"
            )
        if self.curriculum is not None:
            if self.backend == "ray":
                raise ValueError(
                    "RunConfig.backend: the curriculum steps its lessons' envs in this process; "
                    "it does not run on Ray (use --backend local)"
                )
            self._check_curriculum()
        if "local_ratio" in self.env_options or "shared_reward" in self.env_options:
            raise ValueError(
                "RunConfig.env_options: set the training reward with reward, not local_ratio or "
                "shared_reward"
            )

    def _check_curriculum(self) -> None:
        from madrl_fast.curriculum import PAPER_FAMILIES, parse_lessons

        lessons = parse_lessons(self.curriculum)  # ValueError names the bad part
        clash = sorted(set(lessons[0]) & set(self.env_options))
        if clash:
            raise ValueError(f"RunConfig.curriculum: {clash} also set by env_options")
        family = PAPER_FAMILIES.get(self.env)
        for name in ("lesson_threshold", "stop_threshold"):
            value = getattr(self, name)
            if value is None and family is None:
                raise ValueError(
                    f"RunConfig.{name}: the paper gives no curriculum thresholds for "
                    f"{self.env!r} (only {sorted(PAPER_FAMILIES)}); set --lesson-threshold and "
                    "--stop-threshold"
                )
            if value is not None and not (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isfinite(value)
            ):
                raise ValueError(f"RunConfig.{name}: expected a finite number, got {value!r}")
        for name in ("trials_per_round", "iterations_per_trial", "curriculum_eval_episodes"):
            value = getattr(self, name)
            if value is not None and not (is_int(value) and value >= 1):
                raise ValueError(f"RunConfig.{name}: expected a positive integer, got {value!r}")

    def curriculum_settings(self) -> dict[str, Any]:
        """The curriculum's lessons and settings, the paper's defaults filled in."""
        from madrl_fast.curriculum import PAPER_FAMILIES, parse_lessons

        family = PAPER_FAMILIES.get(self.env)

        def pick(value: Any, attribute: str, fallback: Any) -> Any:
            if value is not None:
                return value
            return getattr(family, attribute) if family is not None else fallback

        return {
            "lessons": parse_lessons(self.curriculum),
            "lesson_threshold": float(pick(self.lesson_threshold, "lesson_threshold", None)),
            "stop_threshold": float(pick(self.stop_threshold, "stop_threshold", None)),
            "trials_per_round": int(pick(self.trials_per_round, "trials_per_round", 20)),
            "iterations_per_trial": self.iterations_per_trial,
            "eval_episodes": int(pick(self.curriculum_eval_episodes, "eval_episodes", 20)),
            "ref_running_min": self.curriculum_ref_stop,
        }

    @property
    def iteration_limit(self) -> float:
        """``iterations``, resolved: 100 by default, unlimited (inf) under a time budget."""
        if self.iterations is not None:
            return self.iterations
        return math.inf if self.time_budget_minutes is not None else DEFAULT_ITERATIONS

    def make_env(self, num_envs: int, seed: int = 0, **lesson: Any) -> Any:
        """The task's VecEnv with the training reward mix (``reward`` -> ``local_ratio``, for the
        tasks that have one); ``lesson`` adds a curriculum lesson's options."""
        options = dict(self.env_options, **lesson)
        if self.preset is not None:
            options["preset"] = self.preset
        runtime = dict(num_envs=num_envs, seed=seed, num_threads=self.num_threads)
        try:
            local_ratio = 1.0 if self.reward == "local" else 0.0
            return mf.make(self.env, **runtime, **options, local_ratio=local_ratio)
        except TypeError as e:
            # A task without the option gives every agent the same team reward (Multi-Ant,
            # spec 4.4), so "local" and "global" are the same there.
            if "unknown" not in str(e) or "'local_ratio'" not in str(e):
                raise
        return mf.make(self.env, **runtime, **options)

    def resolve_env_reset_every(self, env: Any, steps: int) -> int:
        """``env_reset_every``, with 0 meaning about ``AUTO_RESET_EPISODES`` episode lengths."""
        if self.env_reset_every > 0:
            return self.env_reset_every
        horizon = getattr(env.config, "max_cycles", steps)
        return max(1, math.ceil(AUTO_RESET_EPISODES * horizon / steps))


# Fields a resumed run takes from the caller; every other field (and the learner's config)
# comes from RUN_DIR/config.json (changing them mid-run would break the continuation).
RUN_CONTROL_FIELDS = (
    "iterations",
    "ray_address",  # a resumed Ray run may join another cluster
    "time_budget_minutes",
    "eval_episodes",
    "eval_deterministic",
    "log_every",
    "progress",
    "checkpoint_every",
    "torch_threads",
)
