"""The training loop, independent of the algorithm: ``train(run_config, learner_config)``.

Each iteration the sample source (a ``LocalSource`` over the run's env, bound to the learner's
stochastic actor, or the learner's own from ``learner.make_source``) collects
``learner.steps_per_iteration(num_envs)`` steps of every env, the learner updates on them, and
the runner writes the metrics row, the TensorBoard scalars, the progress line and (every
``checkpoint_every`` iterations) the checkpoint.  It stops at ``iterations`` or before an
iteration that would end past the time budget, checkpoints, evaluates the final policy on fresh
envs, and draws the learning curve.

Run directory:

======================  =====================================================================
``config.json``         ``{"run": RunConfig fields, "learner": the learner config's fields,
                        "resolved": env config, sizes}``
``metrics.csv``         one row per iteration (``RUN_METRIC_FIELDS`` + the learner's fields)
``checkpoint.pt``       ``{"format", "runner": counters, "learner": learner.state_dict(),
                        "source": source.state_dict(), "torch_rng", "config"}``, written
                        atomically (``runner.files``)
``eval.json``           ``evaluate.evaluate_all`` of the final policy (global return)
``tensorboard/``        TensorBoard event files: every metric per iteration, the evaluation
``learning_curve.png``  global return against agent-steps and wall time
======================  =====================================================================

A resumed run (``resume=RUN_DIR``) takes its config from ``config.json`` except the run-control
fields, restores the learner, torch's generator and the source (a ``LocalSource`` replays its
env), and continues bit-for-bit like an uninterrupted run (asynchronous learners: from the
checkpoint's state, not bit-for-bit).

The first Ctrl-C or SIGTERM stops the run after the current iteration, then checkpoints,
evaluates and plots as at any stop; a second one abandons the iteration (the last checkpoint
stands) or skips the evaluation (``runner.stops``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import torch
from torch.utils.tensorboard import SummaryWriter

from madrl_fast import timing
from madrl_fast.algos.base import EnvSpec, LearnerConfig, SourceContext, learner_class
from madrl_fast.curriculum import DirichletSchedule
from madrl_fast.evaluate import MAX_EVAL_ENVS, evaluate_all
from madrl_fast.runner.clock import budget_clock, cpu_seconds
from madrl_fast.runner.config import RUN_CONTROL_FIELDS, RunConfig
from madrl_fast.runner.files import (
    json_default,
    load_checkpoint,
    remove_stale_temp_files,
    save_checkpoint,
    write_json,
)
from madrl_fast.runner.metrics import RUN_METRIC_FIELDS, MetricsLog, log_scalars
from madrl_fast.runner.plot import plot_learning_curve
from madrl_fast.runner.progress import Progress
from madrl_fast.runner.stops import StopRequest
from madrl_fast.seeding import CURRICULUM_SCHEDULE_KEY, EVAL_SEED_KEY, seed_for
from madrl_fast.sources.curriculum import CurriculumSource
from madrl_fast.sources.local import LocalSource

CHECKPOINT_FORMAT = 3  # 3: runner / learner / source sections (the runner-learner split)


def default_learner_config(algo: str) -> LearnerConfig:
    return learner_class(algo).config_class()


def configs_from_json(data: dict[str, Any]) -> tuple[RunConfig, LearnerConfig]:
    """``config.json``'s content -> (RunConfig, the learner's config)."""
    if "run" not in data or "learner" not in data:
        raise ValueError("config.json: not a run of this version (no 'run'/'learner' sections)")
    names = {f.name for f in dataclasses.fields(RunConfig)}
    run = RunConfig(**{k: v for k, v in data["run"].items() if k in names})
    return run, learner_class(run.algo).config_class.from_dict(data["learner"])


def read_run_configs(run_dir: str | Path) -> tuple[RunConfig, LearnerConfig]:
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir}: no config.json (is this a run directory?)")
    return configs_from_json(json.loads(path.read_text()))


def _resolve_resume(
    run: RunConfig, learner_config: LearnerConfig | None
) -> tuple[RunConfig, LearnerConfig]:
    """With ``resume``: the run's saved configs, with the caller's run-control fields."""
    if run.resume is None:
        return run, learner_config or default_learner_config(run.algo)
    saved_run, saved_learner = read_run_configs(run.resume)
    control = {name: getattr(run, name) for name in RUN_CONTROL_FIELDS}
    resumed = dataclasses.replace(saved_run, **control, run_dir=run.resume, resume=run.resume)
    return resumed, saved_learner


def read_checkpoint(path: Path) -> dict[str, Any]:
    """A run's ``checkpoint.pt``, refused (``ValueError``) unless this version wrote it."""
    checkpoint = load_checkpoint(path)
    if checkpoint.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(
            f"{path}: checkpoint format {checkpoint.get('format')!r}, this version reads "
            f"{CHECKPOINT_FORMAT}"
        )
    return checkpoint


def evaluate_learner(
    run: RunConfig, learner: Any, episodes: int, seed: int, deterministic: bool
) -> dict[str, Any]:
    """``evaluate.evaluate_all`` of the learner's actor on fresh envs of the run's task
    (complete episodes, global return, spec 5.8)."""
    mode = "deterministic" if deterministic else "stochastic"
    with run.make_env(min(episodes, MAX_EVAL_ENVS)) as env:
        return evaluate_all(env, lambda: learner.actor(mode), episodes, seed, deterministic)


def curriculum_source(run: RunConfig, learner: Any, env: Any, reset_every: int) -> CurriculumSource:
    """The source of a ``--curriculum`` run: its lessons and the paper's settings
    (``RunConfig.curriculum_settings``).  It owns ``env`` (the run's, kept for its spaces)."""
    if getattr(learner, "make_source", None) is not None:
        raise ValueError(
            f"RunConfig.curriculum: --algo {run.algo} brings its own sample source (its "
            "workers); the curriculum needs a learner that trains from the runner's batches"
        )
    if not getattr(learner.policy, "any_agent_count", False):
        raise ValueError(
            "RunConfig.curriculum: the lessons change the agent count, which only a "
            "shared-parameter policy (--scheme shared) plays; the concurrent and centralized "
            "schemes have parameters per agent"
        )
    settings = run.curriculum_settings()
    lessons = settings["lessons"]
    schedule = DirichletSchedule(
        len(lessons),
        settings["lesson_threshold"],
        settings["stop_threshold"],
        seed_for(run.seed, CURRICULUM_SCHEDULE_KEY),
        settings["ref_running_min"],
    )
    return CurriculumSource(
        lessons,
        lambda lesson, num_envs, seed: run.make_env(num_envs, seed, **lesson),
        lambda: learner.actor("stochastic"),
        schedule,
        num_envs=run.num_envs,
        seed=run.seed,
        reset_every=reset_every,
        base_agents=env.num_agents,
        iterations_per_trial=settings["iterations_per_trial"],
        trials_per_round=settings["trials_per_round"],
        eval_episodes=settings["eval_episodes"],
        owned_env=env,
    )


def _runner_source(run: RunConfig, env: Any, reset_every: int) -> Any:
    """The source of a learner without its own: ``env`` in this process, or Ray workers."""
    if run.backend == "ray":
        from madrl_fast.sources.ray_workers import RaySource

        return RaySource(run, env, reset_every, run.num_workers, run.ray_address, run.ray_sampling)
    return LocalSource(env, run.seed, reset_every)


def _default_run_dir(run: RunConfig) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{run.env}-seed{run.seed}-{stamp}"


def prepare(run: RunConfig, learner_config: LearnerConfig | None = None) -> Session:
    """Everything before the first iteration: resolves a resume, loads its checkpoint, builds the
    env and the learner, and creates the run directory only once all of that worked.

    The errors a user can cause surface here (``ValueError``/``TypeError`` for bad settings,
    ``FileNotFoundError`` for a missing run, ``FileExistsError`` for a taken run directory), so
    a failed start leaves no run directory behind.  ``Session.run()`` then trains.
    """
    run, learner_config = _resolve_resume(run, learner_config)
    cls = learner_class(run.algo)
    if not isinstance(learner_config, cls.config_class):
        raise TypeError(
            f"learner_config: algo {run.algo!r} takes a {cls.config_class.__name__}, got "
            f"{type(learner_config).__name__}"
        )
    run_dir = Path(run.run_dir) if run.run_dir else _default_run_dir(run)
    ckpt_path = run_dir / "checkpoint.pt"
    checkpoint = None
    if run.resume is not None:
        checkpoint = read_checkpoint(ckpt_path)
    elif ckpt_path.exists():
        raise FileExistsError(f"{run_dir} already holds a run; continue it with --resume {run_dir}")

    env = run.make_env(run.num_envs, run.seed)
    threads = torch.get_num_threads()
    try:
        if run.torch_threads:
            torch.set_num_threads(run.torch_threads)
        torch.manual_seed(run.seed)  # network initialisation, then action sampling
        learner = cls(learner_config, EnvSpec.of(env), run.seed)
        session = Session(run, learner_config, learner, env, run_dir, checkpoint, threads)
    except BaseException:
        torch.set_num_threads(threads)
        env.close()
        raise
    run_dir.mkdir(parents=True, exist_ok=True)
    return session


def train(run: RunConfig, learner_config: LearnerConfig | None = None) -> dict[str, Any]:
    """Runs (or resumes) a training run; returns ``{"run_dir", "iteration", "agent_steps",
    "stop_reason", "eval"}`` (``stop_reason``: "iterations", "time_budget", "SIGINT" or
    "SIGTERM" for a graceful stop, "interrupted" when a second signal abandoned the iteration;
    ``eval`` is None when the evaluation was skipped).

    ``learner_config`` defaults to the learner's defaults; on resume the saved one is used.
    """
    return prepare(run, learner_config).run()


class Session:
    """One process's share of a run: from a fresh start or a checkpoint to the stop.  Owns the
    env (through its source) and torch's thread setting until ``run`` returns."""

    def __init__(
        self,
        run: RunConfig,
        learner_config: LearnerConfig,
        learner: Any,
        env: Any,
        run_dir: Path,
        checkpoint: dict[str, Any] | None,
        torch_threads_before: int,
    ) -> None:
        self.session_start = time.perf_counter()
        self.session_cpu_start = cpu_seconds()  # for budget_clock "cpu"
        self.run_config, self.learner_config, self.learner = run, learner_config, learner
        self.env, self.run_dir, self.checkpoint = env, run_dir, checkpoint
        self._threads_before = torch_threads_before
        self.steps = learner.steps_per_iteration(env.num_envs)
        reset_every = run.resolve_env_reset_every(env, self.steps)
        make_source = getattr(learner, "make_source", None)
        if run.curriculum is not None:
            self.source: Any = curriculum_source(run, learner, env, reset_every)
        elif make_source is None:
            self.source = _runner_source(run, env, reset_every)
            self.source.bind(learner.actor("stochastic"))
        elif run.backend == "ray":
            raise ValueError(
                f"RunConfig.backend: --algo {run.algo} brings its own sample source (its "
                "workers), which does not run on Ray; use --backend local"
            )
        else:  # the learner's own source (algos.base.SourceContext), bound by the learner
            self.source = make_source(SourceContext(env, run.make_env, run.seed, reset_every))
        self.iteration, self.agent_steps, self.wall_time = 0, 0, 0.0
        self.cpu_time = 0.0  # CPU seconds of the iterations (the grid's budget under "cpu")

    def _source_fields(self) -> tuple[str, ...]:
        """The columns the source adds to each metrics row (a curriculum's lesson and scores)."""
        return tuple(getattr(self.source, "metric_fields", ()))

    def _restore(self, checkpoint: dict[str, Any]) -> None:
        self.learner.load_state_dict(checkpoint["learner"])
        torch.set_rng_state(checkpoint["torch_rng"])
        counters = checkpoint["runner"]
        self.iteration, self.agent_steps = counters["iteration"], counters["agent_steps"]
        self.wall_time = counters["wall_time_s"]
        self.cpu_time = counters.get("cpu_time_s", 0.0)  # absent in older checkpoints
        self.source.load_state_dict(checkpoint["source"])

    def _checkpoint(self, clock: float) -> None:
        save_checkpoint(
            self.run_dir / "checkpoint.pt",
            {
                "format": CHECKPOINT_FORMAT,
                "runner": {
                    "iteration": self.iteration,
                    "agent_steps": self.agent_steps,
                    "wall_time_s": clock,
                    "cpu_time_s": self.cpu_time,
                },
                "learner": self.learner.state_dict(),
                "source": self.source.state_dict(),
                "torch_rng": torch.get_rng_state(),
                "config": json.dumps(self._config_json(), default=json_default),
            },
        )

    def _config_json(self) -> dict[str, Any]:
        return {
            "run": dataclasses.asdict(self.run_config),
            "learner": self.learner_config.to_dict(),
        }

    def _resolved(self) -> dict[str, Any]:
        env, T = self.env, self.steps
        return {
            "env_config": dataclasses.asdict(env.config),
            "n_agents": env.num_agents,
            "steps_per_iteration": T,
            "agent_steps_per_iteration": T * env.num_envs * env.num_agents,
            "env_reset_every": getattr(self.source, "reset_every", None),
            "obs_shape": list(env.single_observation_space.shape),
            "action_space": repr(env.single_action_space),
            "policy_parameters": sum(p.numel() for p in self.learner.policy.parameters()),
        }

    def run(self) -> dict[str, Any]:
        try:
            with StopRequest() as stop:
                return self._run(stop)
        finally:
            torch.set_num_threads(self._threads_before)  # process-wide: leave it as found
            self.source.close()

    def _run(self, stop: StopRequest) -> dict[str, Any]:
        run, learner, checkpoint = self.run_config, self.learner, self.checkpoint
        print(f"run directory: {self.run_dir}", flush=True)
        for tmp in remove_stale_temp_files(self.run_dir):  # left by a kill inside a write
            print(f"removed {tmp.name}, left by an interrupted write", flush=True)
        if checkpoint is not None:
            self._restore(checkpoint)
        write_json(
            self.run_dir / "config.json", {**self._config_json(), "resolved": self._resolved()}
        )
        fields = RUN_METRIC_FIELDS + tuple(learner.metric_fields) + self._source_fields()
        resumed = checkpoint is not None
        metrics = MetricsLog(
            self.run_dir / "metrics.csv", fields, keep_until=self.iteration if resumed else None
        )
        # purge_step drops events a killed run logged past its checkpoint.
        writer = SummaryWriter(
            str(self.run_dir / "tensorboard"), purge_step=self.iteration + 1 if resumed else None
        )
        try:
            stop_reason = self._loop(metrics, writer, stop, self.iteration if resumed else -1)
            result = None
            if stop_reason != "interrupted":
                result = self._evaluate()
            if result is None:
                print("evaluation skipped", flush=True)
            else:
                result.update(iteration=self.iteration, agent_steps=self.agent_steps)
                result["stop_reason"] = stop_reason
                write_json(self.run_dir / "eval.json", result)
                for name in ("policy", "heuristic", "random"):
                    if result.get(name) is not None:
                        mean = result[name]["mean_return"]
                        writer.add_scalar(f"eval/{name}_mean_return", mean, self.iteration)
                print(_eval_line(result, run.eval_episodes), flush=True)
        finally:
            writer.close()
        plot_learning_curve(
            self.run_dir / "metrics.csv", self.run_dir / "learning_curve.png", result
        )
        return {
            "run_dir": str(self.run_dir),
            "iteration": self.iteration,
            "agent_steps": self.agent_steps,
            "stop_reason": stop_reason,
            "eval": result,
        }

    def _loop(
        self, metrics: MetricsLog, writer: SummaryWriter, stop: StopRequest, saved_at: int
    ) -> str:
        """Iterates until the limit, the budget or a stop request; returns why it stopped."""
        run, learner, source = self.run_config, self.learner, self.source
        limit = run.iteration_limit
        budget_s = math.inf if run.time_budget_minutes is None else 60 * run.time_budget_minutes
        # The budget's clock (RunConfig.budget_clock) and this session's start on it.
        clock = budget_clock(run.budget_clock)
        started = self.session_start if run.budget_clock == "wall" else self.session_cpu_start
        last_iteration_s = 0.0  # on the budget's clock
        stop_reason = "iterations"
        progress = Progress(
            run.progress,
            f"{run.algo} {run.env}",
            limit,
            self.iteration,
            budget_s,
            run.log_every,
            tuple(learner.metric_fields),
            tuple(getattr(source, "progress_fields", ())),
        )
        try:
            while self.iteration < limit:
                if stop.requested:
                    stop_reason = stop.signal_name or "interrupted"
                    break
                if clock() - started + last_iteration_s > budget_s:
                    stop_reason = "time_budget"
                    break
                if getattr(source, "finished", False):  # a curriculum's stop rule passed
                    stop_reason = "curriculum_done"
                    break
                t_start, cpu_start = time.perf_counter(), cpu_seconds()
                with timing.section("sample"):
                    batch = source.collect(self.steps)
                with timing.section("update"):
                    learned = learner.update(batch)
                self.iteration += 1
                self.agent_steps += batch.agent_steps
                loop_s = time.perf_counter() - t_start
                cpu_s = cpu_seconds() - cpu_start
                self.wall_time += loop_s
                self.cpu_time += cpu_s
                row = {
                    "iteration": self.iteration,
                    "agent_steps": self.agent_steps,
                    "wall_time_s": round(self.wall_time, 4),
                    "agent_steps_per_s": batch.agent_steps / loop_s,
                    "sample_agent_steps_per_s": batch.agent_steps / batch.sample_seconds,
                    **batch.episodes,
                    **learned,
                    **getattr(batch, "source_metrics", {}),
                }
                # The row first, durably when a checkpoint follows: every iteration a checkpoint
                # covers has its row, whenever a kill strikes (resume drops the rows past it).
                save = self.iteration % run.checkpoint_every == 0 or self.iteration == limit
                with timing.section("logging"):
                    metrics.append(row, sync=save)
                if save:
                    t_save = time.perf_counter()
                    with timing.section("checkpoint"):
                        self._checkpoint(self.wall_time)  # its clock excludes its own write
                    saved_at = self.iteration
                    self.wall_time += time.perf_counter() - t_save
                with timing.section("logging"):
                    log_scalars(writer, row)
                    last_iteration_s = loop_s if run.budget_clock == "wall" else cpu_s
                    progress.update(row, batch.global_returns, loop_s)
                timing.iteration_done()  # the breakdown's record of this iteration
        except KeyboardInterrupt:
            # A second signal: the iteration in flight is abandoned (its half-made state is
            # not saved); the last checkpoint stands and a resume continues from it.
            print(f"interrupted: the run continues from iteration {saved_at} on --resume")
            return "interrupted"
        finally:
            progress.close()
        if saved_at != self.iteration:
            metrics.sync()  # the rows this checkpoint covers, durably first
            self._checkpoint(self.wall_time)
        return stop_reason

    def _evaluate(self) -> dict[str, Any] | None:
        """The final policy on fresh envs: complete episodes, global return (spec 5.8); None
        when a signal interrupts it."""
        run = self.run_config
        seed = seed_for(run.seed, EVAL_SEED_KEY)
        print(f"evaluating: {run.eval_episodes} episodes (Ctrl-C skips)", flush=True)
        try:
            return evaluate_learner(
                run, self.learner, run.eval_episodes, seed, run.eval_deterministic
            )
        except KeyboardInterrupt:
            return None


def _eval_line(result: dict[str, Any], episodes: int) -> str:
    def one(r: dict[str, Any]) -> str:
        se = "" if r["stderr"] is None else f" ± {r['stderr']:.3f}"
        return f"{r['mean_return']:.3f}{se}"

    heuristic = result.get("heuristic")
    return (
        f"eval ({episodes} episodes): trained {one(result['policy'])}"
        + (f", heuristic {one(heuristic)}" if heuristic else "")
        + f", random {one(result['random'])} (mean global return ± s.e.)"
    )


def load_run(run_dir: str | Path) -> dict[str, Any]:
    """``{"run", "learner_config", "checkpoint", "learner", "policy"}`` of a run directory, the
    learner's state loaded (its policy in eval mode)."""
    run_dir = Path(run_dir)
    run, learner_config = read_run_configs(run_dir)
    checkpoint = read_checkpoint(run_dir / "checkpoint.pt")
    with run.make_env(1) as env:
        learner = learner_class(run.algo)(learner_config, EnvSpec.of(env), run.seed)
    learner.load_state_dict(checkpoint["learner"])
    learner.policy.eval()
    return {
        "run": run,
        "learner_config": learner_config,
        "checkpoint": checkpoint,
        "learner": learner,
        "policy": learner.policy,
    }
