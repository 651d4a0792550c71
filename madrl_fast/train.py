"""PS-TRPO training: one shared policy for every agent (paper Algorithm 1, spec 5.2 and 5.4).

``python -m madrl_fast.train [--env pursuit] [--iterations N] [--run-dir DIR] ...`` (every
``TrainConfig`` field is a flag; ``--help`` lists them) or ``train(TrainConfig(...))``.

One iteration:

1. collect ``T = ceil(batch_size / (num_envs * n_agents))`` steps of every env with the current
   policy (sampled under ``no_grad``); parameter sharing makes each agent-step a batch row;
2. predict the baseline on the batch *before* refitting it, GAE(γ, λ), standardise;
3. one ``trpo_step`` on the pooled ``T * num_envs * n_agents`` agent-steps;
4. refit the baseline on the discounted returns (the linear baseline sees each row's time step
   within its episode; episodes run across iterations, so a per-env time offset is carried).

Episodes are not cut at iteration boundaries: every env runs its full ``max_cycles`` (REF's
horizon), so an episode usually spans several iterations.  Every ``env_reset_every`` iterations
all envs are reset with a seed derived from ``(seed, iteration)``; in between they only
autoreset.  The env's random generator cannot be saved, so the checkpoint keeps the actions
played since the last seeded reset and ``resume`` replays them: a resumed run continues
bit-for-bit like an uninterrupted one.

Run directory:

================  ===========================================================================
``config.json``   the ``TrainConfig`` fields, plus ``"resolved"`` (env config, rollout sizes)
``metrics.csv``   one row per iteration (see ``METRIC_FIELDS``)
``checkpoint.pt`` policy, baseline, counters, torch RNG state, env replay log (written
                  atomically: temp file in the same directory, fsync, ``os.replace``)
``eval.json``     ``evaluate.evaluate_all`` of the final policy (global return)
================  ===========================================================================

Not included: TensorBoard events and the learning-curve plot (tensorboard and matplotlib are
not dependencies; ``metrics.csv`` has the curve).
"""

from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import inspect
import json
import math
import os
import tempfile
import textwrap
import time
import typing
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import madrl_fast as mf
from madrl_fast.algos.trpo import TRPOConfig, trpo_step
from madrl_fast.baselines import LinearFeatureBaseline, MLPValueBaseline
from madrl_fast.evaluate import EVAL_SEED_KEY, MAX_EVAL_ENVS, TorchPolicy, evaluate_all
from madrl_fast.nets import make_policy
from madrl_fast.rollout import (
    RolloutBuffer,
    bootstrap_values,
    collect,
    discounted_returns,
    episode_time_index,
    flat,
    gae,
    next_time_offset,
    standardize,
)

CHECKPOINT_FORMAT = 1
TRAIN_SEED_KEY = 1  # seed_for(seed, TRAIN_SEED_KEY, iteration): the seeded env resets
AUTO_RESET_EPISODES = 10  # env_reset_every=0: reset after about this many max_cycles of steps
GRU_NOT_IMPLEMENTED = (
    "policy='gru' is not implemented in the PS-TRPO trainer yet (needs sequence batches with "
    "per-agent hidden states); use policy='mlp' or 'cnn'"
)


@dataclass
class TrainConfig:
    """PS-TRPO run settings (defaults: the paper's Pursuit experiment, spec 5.4)."""

    env: str = "pursuit"
    """Task id, a key of madrl_fast.REGISTRY."""
    preset: str | None = None
    """Env preset ("paper", "pettingzoo"); None = the env's default (paper)."""
    env_options: dict[str, Any] = field(default_factory=dict)
    """Env config overrides (CLI: repeated --env-option KEY=VALUE, VALUE read by literal_eval)."""
    num_envs: int = 16
    """Envs stepped in parallel."""
    num_threads: int = 1
    """Threads the env kernel splits the envs over."""
    seed: int = 0
    """Seeds the policy/baseline initialisation, action sampling and env resets."""
    iterations: int = 100
    """TRPO iterations to run in total (a resumed run continues up to this count)."""
    batch_size: int = 24000
    """Agent-steps per iteration (paper 24000); the rollout is ceil(batch / (envs * agents))."""
    gamma: float = 0.99
    """Discount (paper 0.99; the REF runner's default was 0.95)."""
    gae_lambda: float = 0.99
    """GAE lambda (REF runner default)."""
    baseline: Literal["linear", "mlp"] = "linear"
    """Value baseline: REF's linear feature regression or a 100-50-25 tanh MLP."""
    bootstrap_truncation: bool = False
    """GAE bootstraps V(final_obs) at max_cycles time-outs (REF: no; baseline targets never do)."""
    reward: Literal["local", "global"] = "local"
    """Training reward: the env's local_ratio 1 (local, REF) or 0 (team mean)."""
    max_kl: float = 0.01
    """TRPO trust-region radius on the mean KL."""
    cg_iters: int = 10
    """Conjugate-gradient iterations."""
    cg_damping: float = 1e-5
    """Damping of the Fisher-vector product."""
    policy: Literal["mlp", "cnn", "gru"] = "mlp"
    """Policy network ("cnn" needs an image obs_layout; "gru" is not implemented yet)."""
    hidden: tuple[int, ...] = (100, 50, 25)
    """Hidden layer widths of the policy."""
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
    log_every: int = 1
    """Print a progress line every this many iterations."""
    checkpoint_every: int = 1
    """Write checkpoint.pt every this many iterations (and always at the end)."""
    resume: str | None = None
    """Continue the run in this directory (its config.json wins, except run-control fields)."""

    def __post_init__(self) -> None:
        self.hidden = tuple(self.hidden)  # JSON and argparse give lists
        self.env_options = dict(self.env_options)
        positive = ("num_envs", "num_threads", "iterations", "batch_size", "cg_iters")
        positive += ("eval_episodes", "log_every", "checkpoint_every")
        checks = {n: _is_int(getattr(self, n)) and getattr(self, n) >= 1 for n in positive}
        checks |= {
            "seed": _is_int(self.seed) and 0 <= self.seed < 2**63,
            "env_reset_every": _is_int(self.env_reset_every) and self.env_reset_every >= 0,
            "gamma": 0.0 <= self.gamma <= 1.0,
            "gae_lambda": 0.0 <= self.gae_lambda <= 1.0,
            "max_kl": self.max_kl > 0,
            "cg_damping": self.cg_damping >= 0,
            "baseline": self.baseline in ("linear", "mlp"),
            "reward": self.reward in ("local", "global"),
            "policy": self.policy in ("mlp", "cnn", "gru"),
            "hidden": all(_is_int(h) and h >= 1 for h in self.hidden),
            "time_budget_minutes": self.time_budget_minutes is None or self.time_budget_minutes > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"TrainConfig.{name}: invalid value {getattr(self, name)!r}")
        if self.env not in mf.REGISTRY:
            raise ValueError(f"TrainConfig.env: unknown task {self.env!r}; {sorted(mf.REGISTRY)}")


# Fields a resumed run takes from the caller; every other field comes from RUN_DIR/config.json
# (changing them mid-run would break the continuation).
RUN_CONTROL_FIELDS = (
    "iterations",
    "time_budget_minutes",
    "eval_episodes",
    "eval_deterministic",
    "log_every",
    "checkpoint_every",
)

METRIC_FIELDS = (
    "iteration",  # iterations completed
    "agent_steps",  # agent-steps sampled so far
    "wall_time_s",  # training seconds so far (summed over resumed sessions)
    "agent_steps_per_s",  # this iteration, whole loop (sampling, fits, TRPO, checkpoint)
    "sample_agent_steps_per_s",  # this iteration, sampling alone (policy + env)
    "episodes",  # episodes completed during this iteration
    "global_return",  # their mean team return (nan when none completed)
    "local_return",  # their mean per-agent local return
    "return",  # their mean per-agent return under the training reward
    "kl",  # mean KL(old || new) of the TRPO step
    "surrogate_improvement",  # surrogate after - before
    "line_search",  # trpo_step status ("accepted", "line_search_failed", ...)
    "backtracks",  # line-search shrinks before the accepted point
    "entropy",  # mean policy entropy on the batch before the step
    "baseline_mse",  # baseline fit error on this batch's returns
)


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def seed_for(seed: int, *keys: int) -> int:
    """A 64-bit seed derived from ``(seed, *keys)`` (independent streams per key)."""
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1, np.uint64)[0])


# ------------------------------------------------------------------------------------------------
# building blocks


def make_env(config: TrainConfig, num_envs: int, seed: int = 0) -> Any:
    """The task's VecEnv with the training reward mix (``reward`` -> ``local_ratio``)."""
    options = dict(config.env_options)
    if "local_ratio" in options or "shared_reward" in options:
        raise ValueError("set the training reward with TrainConfig.reward, not env_options")
    options["local_ratio"] = 1.0 if config.reward == "local" else 0.0
    if config.preset is not None:
        options["preset"] = config.preset
    return mf.make(
        config.env, num_envs=num_envs, seed=seed, num_threads=config.num_threads, **options
    )


def build_policy(config: TrainConfig, env: Any) -> nn.Module:
    """The shared policy for ``env``'s single-agent spaces."""
    if config.policy == "gru":
        raise NotImplementedError(GRU_NOT_IMPLEMENTED)
    return make_policy(
        config.policy, env.single_observation_space, env.single_action_space, hidden=config.hidden
    )


def build_baseline(config: TrainConfig, env: Any) -> LinearFeatureBaseline | MLPValueBaseline:
    if config.baseline == "linear":
        return LinearFeatureBaseline()
    return MLPValueBaseline(math.prod(env.single_observation_space.shape), seed=config.seed)


def baseline_state(baseline: LinearFeatureBaseline | MLPValueBaseline) -> dict[str, Any]:
    """Everything a baseline needs to continue exactly (tensors and Python scalars only)."""
    if isinstance(baseline, LinearFeatureBaseline):
        coeffs = None if baseline.coeffs is None else torch.from_numpy(baseline.coeffs.copy())
        return {"kind": "linear", "coeffs": coeffs, "reg_used": baseline.reg_used}
    return {
        "kind": "mlp",
        "net": baseline.net.state_dict(),
        "optimizer": baseline.optimizer.state_dict(),
        "generator": baseline._generator.get_state(),  # minibatch shuffling stream
        "return_mean": baseline.return_mean,
        "return_std": baseline.return_std,
        "fitted": baseline.fitted,
    }


def load_baseline_state(
    baseline: LinearFeatureBaseline | MLPValueBaseline, state: dict[str, Any]
) -> None:
    if isinstance(baseline, LinearFeatureBaseline):
        coeffs = state["coeffs"]
        baseline.coeffs = None if coeffs is None else coeffs.numpy().astype(np.float64)
        baseline.reg_used = state["reg_used"]
        return
    baseline.net.load_state_dict(state["net"])
    baseline.optimizer.load_state_dict(state["optimizer"])
    baseline._generator.set_state(state["generator"])
    baseline.return_mean, baseline.return_std = state["return_mean"], state["return_std"]
    baseline.fitted = state["fitted"]


def resolve_env_reset_every(config: TrainConfig, env: Any, T: int) -> int:
    """``env_reset_every``, with 0 meaning about ``AUTO_RESET_EPISODES`` episode lengths."""
    if config.env_reset_every > 0:
        return config.env_reset_every
    horizon = getattr(env.config, "max_cycles", T)
    return max(1, math.ceil(AUTO_RESET_EPISODES * horizon / T))


# ------------------------------------------------------------------------------------------------
# files


def atomic_write_bytes(path: Path, write: Any) -> None:
    """Calls ``write(file)`` on a temp file next to ``path``, fsyncs it, then renames it over.

    Readers see the old file or the complete new one, never a partial file; on any error the
    temp file is removed and ``path`` is untouched.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # make the rename itself durable
        dir_fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def save_checkpoint(path: Path, checkpoint: dict[str, Any]) -> None:
    atomic_write_bytes(path, lambda f: torch.save(checkpoint, f))


def write_json(path: Path, obj: Any) -> None:
    data = (json.dumps(obj, indent=2, default=_json_default) + "\n").encode()
    atomic_write_bytes(path, lambda f: f.write(data))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple | set):
        return list(obj)
    raise TypeError(f"not JSON serialisable: {obj!r}")


def config_from_dict(data: dict[str, Any]) -> TrainConfig:
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    return TrainConfig(**{k: v for k, v in data.items() if k in names})


def load_run(run_dir: str | Path) -> dict[str, Any]:
    """``{"config", "checkpoint", "policy"}`` of a run directory, the policy's weights loaded."""
    run_dir = Path(run_dir)
    config = config_from_dict(json.loads((run_dir / "config.json").read_text()))
    checkpoint = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    with make_env(config, 1) as env:
        policy = build_policy(config, env)
    policy.load_state_dict(checkpoint["policy"])
    policy.eval()
    return {"config": config, "checkpoint": checkpoint, "policy": policy}


class MetricsLog:
    """Appends rows to ``metrics.csv``; on resume drops rows past the checkpoint's iteration."""

    def __init__(self, path: Path, keep_until: int | None = None):
        self.path = path
        rows: list[dict[str, str]] = []
        if keep_until is not None and path.exists():
            # A crash between a metrics row and its checkpoint leaves rows to drop.
            with path.open(newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["iteration"]) <= keep_until]
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, METRIC_FIELDS)
            writer.writeheader()
            writer.writerows(rows)

    def append(self, row: dict[str, Any]) -> None:
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, METRIC_FIELDS).writerow(row)


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """metrics.csv as dicts with numbers parsed (``line_search`` stays a string)."""
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for key, value in row.items():
            if key != "line_search":
                row[key] = float(value)
    return rows


# ------------------------------------------------------------------------------------------------
# the trainer


class _EpisodeStats:
    """Statistics of the episodes that complete during one rollout (``collect``'s ``on_step``)."""

    def __init__(self) -> None:
        self.global_returns: list[float] = []
        self.local_returns: list[float] = []
        self.returns: list[float] = []

    def __call__(self, t: int, info: dict[str, Any]) -> None:
        done = info["_episode"]  # (E,) bool; info arrays are views valid only now
        if done.any():
            episode = info["episode"]
            self.global_returns += episode["global_return"][done].tolist()
            self.local_returns += episode["local_return"][done].mean(axis=1).tolist()
            self.returns += episode["return"][done].mean(axis=1).tolist()

    @staticmethod
    def _mean(values: list[float]) -> float:
        return float(np.mean(values)) if values else float("nan")

    def row(self) -> dict[str, Any]:
        return {
            "episodes": len(self.global_returns),
            "global_return": self._mean(self.global_returns),
            "local_return": self._mean(self.local_returns),
            "return": self._mean(self.returns),
        }


def _replay(env: Any, seed: int, actions: np.ndarray) -> np.ndarray:
    """Seeded reset, then ``actions[t]`` step by step: the env's state and RNG as they were."""
    obs, _ = env.reset(seed=seed)
    for step_actions in actions:
        obs = env.step(step_actions)[0]
    return obs


def _action_log_dtype(space: gym.Space) -> np.dtype:
    if isinstance(space, gym.spaces.Discrete):
        return np.dtype(np.uint8 if space.n <= 256 else np.int32)
    return np.dtype(np.float32)  # exactly the float32 the env was given


def _env_actions(log: np.ndarray, space: gym.Space) -> np.ndarray:
    return log.astype(np.int32) if isinstance(space, gym.spaces.Discrete) else log


def _resolve_resume(config: TrainConfig) -> TrainConfig:
    """With ``resume``: the run's saved config, with the caller's run-control fields."""
    if config.resume is None:
        return config
    saved = json.loads((Path(config.resume) / "config.json").read_text())
    control = {name: getattr(config, name) for name in RUN_CONTROL_FIELDS}
    return dataclasses.replace(
        config_from_dict(saved), **control, run_dir=config.resume, resume=config.resume
    )


def _default_run_dir(config: TrainConfig) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{config.env}-seed{config.seed}-{stamp}"


def _progress(row: dict[str, Any], total: int) -> str:
    g = row["global_return"]
    ret = "     n/a" if math.isnan(g) else f"{g:8.3f}"
    rate, sample_rate = row["agent_steps_per_s"], row["sample_agent_steps_per_s"]
    return (
        f"iter {int(row['iteration']):5d}/{total} | {int(row['agent_steps']):>11,} agent-steps | "
        f"{rate:9,.0f} agent-steps/s (sampling {sample_rate:10,.0f}) | "
        f"global return {ret} ({row['episodes']} eps) | kl {row['kl']:.4f} {row['line_search']}"
    )


def train(config: TrainConfig) -> dict[str, Any]:
    """Runs (or resumes) PS-TRPO; returns ``{"run_dir", "iteration", "agent_steps",
    "stop_reason", "eval"}`` (``stop_reason``: "iterations" or "time_budget")."""
    session_start = time.perf_counter()
    config = _resolve_resume(config)
    run_dir = Path(config.run_dir) if config.run_dir else _default_run_dir(config)
    ckpt_path = run_dir / "checkpoint.pt"
    if config.policy == "gru":  # before anything is written
        raise NotImplementedError(GRU_NOT_IMPLEMENTED)
    checkpoint = None
    if config.resume is not None:
        checkpoint = torch.load(ckpt_path, weights_only=True)
        if checkpoint.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{ckpt_path}: unsupported checkpoint format")
    elif ckpt_path.exists():
        raise FileExistsError(f"{run_dir} already holds a run; pass resume={str(run_dir)!r}")
    run_dir.mkdir(parents=True, exist_ok=True)

    env = make_env(config, config.num_envs, config.seed)
    try:
        return _train(config, env, run_dir, checkpoint, session_start)
    finally:
        env.close()


def _train(
    config: TrainConfig,
    env: Any,
    run_dir: Path,
    checkpoint: dict[str, Any] | None,
    session_start: float,
) -> dict[str, Any]:
    E, A = env.num_envs, env.num_agents
    T = math.ceil(config.batch_size / (E * A))
    reset_every = resolve_env_reset_every(config, env, T)
    action_space = env.single_action_space

    torch.manual_seed(config.seed)  # policy initialisation, then action sampling
    policy = build_policy(config, env)
    baseline = build_baseline(config, env)
    trpo_config = TRPOConfig(
        max_kl=config.max_kl, cg_iters=config.cg_iters, cg_damping=config.cg_damping
    )
    actor = TorchPolicy(policy, action_space)
    buffer = RolloutBuffer.for_env(env, T)

    iteration, agent_steps, wall_time = 0, 0, 0.0
    action_log: list[np.ndarray] = []  # actions since the last seeded reset, (T, E, A, ...) each
    time_offset = np.zeros(E, np.int64)
    obs: np.ndarray | None = None
    if checkpoint is not None:
        policy.load_state_dict(checkpoint["policy"])
        load_baseline_state(baseline, checkpoint["baseline"])
        torch.set_rng_state(checkpoint["torch_rng"])
        iteration, agent_steps = checkpoint["iteration"], checkpoint["agent_steps"]
        wall_time = checkpoint["wall_time_s"]
        time_offset = checkpoint["time_offset"].numpy().astype(np.int64)
        if iteration % reset_every:  # else the loop starts with a seeded reset anyway
            logged = checkpoint["action_log"].numpy()
            reset_seed = seed_for(config.seed, TRAIN_SEED_KEY, checkpoint["reset_iteration"])
            obs = _replay(env, reset_seed, _env_actions(logged, action_space))
            action_log = [logged]

    resolved = {
        "env_config": dataclasses.asdict(env.config),
        "n_agents": A,
        "steps_per_iteration": T,
        "agent_steps_per_iteration": T * E * A,
        "env_reset_every": reset_every,
        "obs_shape": list(env.single_observation_space.shape),
        "action_space": repr(action_space),
        "policy_parameters": sum(p.numel() for p in policy.parameters()),
    }
    write_json(run_dir / "config.json", {**dataclasses.asdict(config), "resolved": resolved})
    metrics = MetricsLog(run_dir / "metrics.csv", keep_until=iteration if checkpoint else None)

    def make_checkpoint(clock: float) -> dict[str, Any]:
        # The iteration of the seeded reset that the replay starts from; on a multiple of
        # reset_every the next iteration resets anyway and there is nothing to replay.
        reset_iteration = iteration - iteration % reset_every
        replay = action_log if iteration % reset_every else []
        log = np.concatenate(replay) if replay else np.zeros((0,), np.uint8)
        return {
            "format": CHECKPOINT_FORMAT,
            "iteration": iteration,
            "agent_steps": agent_steps,
            "wall_time_s": clock,
            "policy": policy.state_dict(),
            "baseline": baseline_state(baseline),
            "torch_rng": torch.get_rng_state(),
            "reset_iteration": reset_iteration,
            "action_log": torch.from_numpy(log),
            "time_offset": torch.from_numpy(time_offset.copy()),
            "config": json.dumps(dataclasses.asdict(config), default=_json_default),
        }

    budget_s = math.inf if config.time_budget_minutes is None else 60 * config.time_budget_minutes
    last_iteration_s = 0.0
    stop_reason = "iterations"
    saved_at = iteration if checkpoint is not None else -1
    while iteration < config.iterations:
        if time.perf_counter() - session_start + last_iteration_s > budget_s:
            stop_reason = "time_budget"
            break
        t_start = time.perf_counter()
        if iteration % reset_every == 0:
            obs, _ = env.reset(seed=seed_for(config.seed, TRAIN_SEED_KEY, iteration))
            action_log, time_offset = [], np.zeros(E, np.int64)

        # 1. Sample T steps of every env; each agent-step is a row of the shared batch.
        stats = _EpisodeStats()
        obs = collect(env, actor.act, buffer, obs, on_step=stats)
        sample_s = time.perf_counter() - t_start
        action_log.append(buffer.actions.astype(_action_log_dtype(action_space)))

        # 2. Advantages with the baseline as fitted on the previous batches.
        t_index = episode_time_index(buffer.terminated, buffer.truncated, time_offset)  # (T, E)
        obs_rows = flat(buffer.obs)  # (N, *obs_shape), N = T * E * A
        t_rows = flat(t_index, A)  # (N,)
        buffer.values[:] = baseline.predict(obs_rows, t_rows).reshape(T, E, A)
        next_values = bootstrap_values(
            buffer, baseline.predict, t_index, config.bootstrap_truncation
        )
        advantages, _ = gae(
            buffer.rewards,
            buffer.values,
            next_values,
            buffer.terminated,
            buffer.truncated,
            config.gamma,
            config.gae_lambda,
            config.bootstrap_truncation,
        )
        advantages = standardize(advantages)  # (T, E, A)

        # 3. One TRPO step on the pooled batch: parameter sharing = agents are batch rows.
        obs_t = torch.from_numpy(obs_rows)
        with torch.no_grad():
            entropy = policy(obs_t).entropy().mean().item()
        step = trpo_step(
            policy,
            lambda net, batch: net(batch),
            obs_t,
            torch.from_numpy(flat(buffer.actions)),
            torch.from_numpy(flat(advantages).astype(np.float32)),
            torch.from_numpy(flat(buffer.log_probs)),
            trpo_config,
        )

        # 4. Refit the baseline on discounted reward-to-go.  The buffer's end is no episode end:
        # episodes still running there continue from V(last_obs), as in GAE.
        returns = discounted_returns(
            buffer.rewards,
            buffer.terminated,
            buffer.truncated,
            config.gamma,
            tail_values=next_values[-1],
        )
        baseline_mse = baseline.fit(obs_rows, t_rows, flat(returns))
        time_offset = next_time_offset(t_index, buffer.terminated, buffer.truncated)

        iteration += 1
        agent_steps += T * E * A
        if iteration % config.checkpoint_every == 0 or iteration == config.iterations:
            # The checkpoint's clock excludes its own write; the metrics row includes it.
            save_checkpoint(
                run_dir / "checkpoint.pt",
                make_checkpoint(wall_time + time.perf_counter() - t_start),
            )
            saved_at = iteration
        loop_s = time.perf_counter() - t_start  # whole loop: sampling, fits, TRPO, checkpoint
        wall_time += loop_s
        row = {
            "iteration": iteration,
            "agent_steps": agent_steps,
            "wall_time_s": round(wall_time, 4),
            "agent_steps_per_s": T * E * A / loop_s,
            "sample_agent_steps_per_s": T * E * A / sample_s,
            **stats.row(),
            "kl": step["kl"],
            "surrogate_improvement": step["improvement"],
            "line_search": step["status"],
            "backtracks": step["backtracks"],
            "entropy": entropy,
            "baseline_mse": baseline_mse,
        }
        metrics.append(row)
        last_iteration_s = loop_s
        if iteration % config.log_every == 0 or iteration == config.iterations:
            print(_progress(row, config.iterations), flush=True)

    if saved_at != iteration:
        save_checkpoint(run_dir / "checkpoint.pt", make_checkpoint(wall_time))

    # Final evaluation on fresh envs: complete episodes, global return (spec 5.8).
    episodes = config.eval_episodes
    eval_seed = seed_for(config.seed, EVAL_SEED_KEY)
    with make_env(config, min(episodes, MAX_EVAL_ENVS)) as eval_env:
        result = evaluate_all(eval_env, policy, episodes, eval_seed, config.eval_deterministic)
    result.update(iteration=iteration, agent_steps=agent_steps, stop_reason=stop_reason)
    write_json(run_dir / "eval.json", result)
    heuristic = result["heuristic"]
    print(
        f"eval ({episodes} episodes): trained {result['mean_return']:.3f}"
        + (f", heuristic {heuristic['mean_return']:.3f}" if heuristic else "")
        + f", random {result['random']['mean_return']:.3f} (mean global return)",
        flush=True,
    )
    return {
        "run_dir": str(run_dir),
        "iteration": iteration,
        "agent_steps": agent_steps,
        "stop_reason": stop_reason,
        "eval": result,
    }


# ------------------------------------------------------------------------------------------------
# command line (generated from TrainConfig's fields and their docstrings)


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass: the string literal after each annotated field."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for node, after in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def parse_env_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` -> (key, value); VALUE via ``ast.literal_eval``, else the raw string."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value  # bare words such as map_kind=complex


def _scalar_type(hint: Any) -> Any:
    """``X | None`` -> X; other hints unchanged."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if type(None) in typing.get_args(hint) and len(args) == 1:
        return args[0]
    return hint


def build_parser() -> argparse.ArgumentParser:
    """An argparse parser with one flag per ``TrainConfig`` field (unset flags are absent)."""
    parser = argparse.ArgumentParser(
        prog="python -m madrl_fast.train",
        description="Parameter-sharing TRPO on a madrl_fast task.",
        argument_default=argparse.SUPPRESS,  # absent flags keep the dataclass default
    )
    hints = typing.get_type_hints(TrainConfig)
    docs = field_docs(TrainConfig)
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        help_text = f"{docs.get(f.name, '')} (default: {default!r})"
        hint = _scalar_type(hints[f.name])
        origin = typing.get_origin(hint)
        if f.name == "env_options":
            parser.add_argument(
                "--env-option",
                dest="env_options",
                action="append",
                type=parse_env_option,
                metavar="KEY=VALUE",
                help=f"{docs[f.name]} Repeatable.",
            )
        elif hint is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, help=help_text)
        elif origin is tuple:
            parser.add_argument(flag, nargs="+", type=int, metavar="N", help=help_text)
        elif origin is Literal:
            parser.add_argument(flag, choices=typing.get_args(hint), help=help_text)
        else:
            parser.add_argument(flag, type=hint, help=help_text)
    return parser


def parse_args(argv: list[str] | None = None) -> TrainConfig:
    """Command-line arguments -> ``TrainConfig`` (argparse exits with a message on errors)."""
    parser = build_parser()
    given = vars(parser.parse_args(argv))
    if "env_options" in given:
        given["env_options"] = dict(given["env_options"])  # a repeated key: the last one wins
    if given.get("resume") is not None:
        fixed = sorted(set(given) - set(RUN_CONTROL_FIELDS) - {"resume"})
        if fixed:
            flags = ", ".join("--" + name.replace("_", "-") for name in fixed)
            parser.error(
                f"{flags}: cannot be changed on --resume (the run's config.json holds them); "
                f"only {', '.join('--' + n.replace('_', '-') for n in RUN_CONTROL_FIELDS)} can"
            )
    try:
        return TrainConfig(**given)
    except ValueError as e:
        parser.error(str(e))
        raise  # unreachable: parser.error exits


def main(argv: list[str] | None = None) -> dict[str, Any]:
    config = parse_args(argv)
    result = train(config)
    print(f"run directory: {result['run_dir']} (stopped: {result['stop_reason']})")
    return result


if __name__ == "__main__":
    main()
