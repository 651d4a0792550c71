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
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"RunConfig.{name}: invalid value {getattr(self, name)!r}")
        if self.env not in registry.TASKS:
            raise ValueError(f"RunConfig.env: unknown task {self.env!r}; {mf.tasks()}")
        if self.algo not in ALGOS:
            raise ValueError(f"RunConfig.algo: unknown learner {self.algo!r}; {sorted(ALGOS)}")
        if "local_ratio" in self.env_options or "shared_reward" in self.env_options:
            raise ValueError(
                "RunConfig.env_options: set the training reward with reward, not local_ratio or "
                "shared_reward"
            )

    @property
    def iteration_limit(self) -> float:
        """``iterations``, resolved: 100 by default, unlimited (inf) under a time budget."""
        if self.iterations is not None:
            return self.iterations
        return math.inf if self.time_budget_minutes is not None else DEFAULT_ITERATIONS

    def make_env(self, num_envs: int, seed: int = 0) -> Any:
        """The task's VecEnv with the training reward mix (``reward`` -> ``local_ratio``, for the
        tasks that have one)."""
        options = dict(self.env_options)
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
    "time_budget_minutes",
    "eval_episodes",
    "eval_deterministic",
    "log_every",
    "progress",
    "checkpoint_every",
    "torch_threads",
)
