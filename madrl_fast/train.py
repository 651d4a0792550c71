"""TRPO training of multi-agent policies (paper Algorithm 1, spec 5.2 and 5.4); PS-TRPO by default.

``python -m madrl_fast.train [--env pursuit] [--scheme shared] [--policy mlp] [--iterations N]
[--run-dir DIR] [--time-budget MINUTES] ...`` (every ``TrainConfig`` field is a flag; ``--help``
lists them) or ``train(TrainConfig(...))``.

One iteration:

1. collect ``T`` steps of every env with the current policy (sampled under ``no_grad``):
   ``T = ceil(batch_size / (num_envs * n_agents))`` for ``shared`` (the batch counts
   agent-steps), ``ceil(batch_size / num_envs)`` for ``concurrent`` and ``centralized`` (env
   steps, spec 5.2); a recurrent policy carries each agent's hidden state and previous action
   across steps and iterations, reset where an episode starts;
2. predict the baseline on the batch *before* refitting it, GAE(γ, λ), standardise;
3. the TRPO step of the scheme (``madrl_fast.schemes``): ``shared`` pools every agent-step into
   one batch; ``concurrent`` gives each agent's weights its own trust region
   (``grouped_trpo_step``); ``centralized`` steps the joint (factored) policy on env-steps with
   the team-mean reward.  Recurrent policies are unrolled over the whole ``(T, E, A)`` buffer
   from the carried state, with the episode starts inside it resetting the state;
4. refit the baseline on the discounted returns (the linear baseline sees each row's time step
   within its episode; episodes run across iterations, so a per-env time offset is carried).

Episodes are not cut at iteration boundaries: every env runs its full ``max_cycles`` (REF's
horizon), so an episode usually spans several iterations.  Every ``env_reset_every`` iterations
all envs are reset with a seed derived from ``(seed, iteration)``; in between they only
autoreset.  The env's random generator cannot be saved, so the checkpoint keeps the actions
played since the last seeded reset and ``resume`` replays them: a resumed run continues
bit-for-bit like an uninterrupted one.

Run directory:

======================  =====================================================================
``config.json``         the ``TrainConfig`` fields, plus ``"resolved"`` (env config, sizes)
``metrics.csv``         one row per iteration (see ``METRIC_FIELDS``)
``checkpoint.pt``       policy, baseline, counters, torch RNG state, env replay log, the
                        recurrent actor's carried state (written atomically: temp file in
                        the same directory, fsync, ``os.replace``)
``eval.json``           ``evaluate.evaluate_all`` of the final policy (global return)
``tensorboard/``        TensorBoard event files: every metric per iteration, the evaluation
``learning_curve.png``  global return against agent-steps and wall time (at the end of the
                        run, also when the time budget stops it)
======================  =====================================================================
"""

from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import inspect
import io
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
from torch.distributions import Independent
from torch.utils.tensorboard import SummaryWriter
from tqdm.auto import tqdm

import madrl_fast as mf
from madrl_fast import registry
from madrl_fast.algos.trpo import TRPOConfig, grouped_trpo_step, trpo_step
from madrl_fast.baselines import LinearFeatureBaseline, MLPValueBaseline, PerAgentBaselines
from madrl_fast.evaluate import EVAL_SEED_KEY, MAX_EVAL_ENVS, TorchPolicy, evaluate_all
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
from madrl_fast.schemes import (
    SCHEMES,
    build_scheme_policy,
    joint_observation_space,
    learner_view,
    rollout_steps,
)

CHECKPOINT_FORMAT = 2  # 2: scheme policies (state-dict keys under base./stacked.), GRU carry
TRAIN_SEED_KEY = 1  # seed_for(seed, TRAIN_SEED_KEY, iteration): the seeded env resets
AUTO_RESET_EPISODES = 10  # env_reset_every=0: reset after about this many max_cycles of steps


@dataclass
class TrainConfig:
    """PS-TRPO run settings (defaults: the paper's Pursuit experiment, spec 5.4)."""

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
    torch_threads: int = 0
    """torch intra-op threads for the run (0 = torch's default); 1 is much faster for small nets
    on a busy machine."""
    scheme: Literal["shared", "concurrent", "centralized"] = "shared"
    """Multi-agent scheme: one shared policy, one policy per agent, or one joint policy."""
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
    fvp: Literal["autograd", "finite_difference"] = "autograd"
    """Fisher-vector products by double backprop, or by finite differences (REF's GRU path)."""
    policy: Literal["mlp", "cnn", "gru"] = "mlp"
    """Policy network ("cnn" needs an image obs_layout; "gru" is a GRU-32 on [obs, prev action])."""
    hidden: tuple[int, ...] = (100, 50, 25)
    """Hidden layer widths of the policy (for "gru": its feature MLP before the GRU)."""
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
    progress: bool = True
    """Show a tqdm progress bar (iteration, agent-steps/s, returns) on stderr."""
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
            "torch_threads": _is_int(self.torch_threads) and self.torch_threads >= 0,
            "gamma": 0.0 <= self.gamma <= 1.0,
            "gae_lambda": 0.0 <= self.gae_lambda <= 1.0,
            "max_kl": self.max_kl > 0,
            "cg_damping": self.cg_damping >= 0,
            "baseline": self.baseline in ("linear", "mlp"),
            "reward": self.reward in ("local", "global"),
            "policy": self.policy in ("mlp", "cnn", "gru"),
            "scheme": self.scheme in SCHEMES,
            "fvp": self.fvp in ("autograd", "finite_difference"),
            "hidden": all(_is_int(h) and h >= 1 for h in self.hidden),
            "time_budget_minutes": self.time_budget_minutes is None or self.time_budget_minutes > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"TrainConfig.{name}: invalid value {getattr(self, name)!r}")
        if self.env not in registry.TASKS:
            raise ValueError(f"TrainConfig.env: unknown task {self.env!r}; {sorted(registry.TASKS)}")
        if self.scheme == "centralized" and self.policy == "gru":
            raise ValueError("TrainConfig.policy: scheme 'centralized' supports 'mlp' or 'cnn'")


# Fields a resumed run takes from the caller; every other field comes from RUN_DIR/config.json
# (changing them mid-run would break the continuation).
RUN_CONTROL_FIELDS = (
    "iterations",
    "time_budget_minutes",
    "eval_episodes",
    "eval_deterministic",
    "log_every",
    "progress",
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
    """The task's VecEnv with the training reward mix (``reward`` -> ``local_ratio``, for the
    tasks that have one)."""
    options = dict(config.env_options)
    if "local_ratio" in options or "shared_reward" in options:
        raise ValueError("set the training reward with TrainConfig.reward, not env_options")
    if config.preset is not None:
        options["preset"] = config.preset
    runtime = dict(num_envs=num_envs, seed=seed, num_threads=config.num_threads)
    try:
        local_ratio = 1.0 if config.reward == "local" else 0.0
        return mf.make(config.env, **runtime, **options, local_ratio=local_ratio)
    except TypeError as e:
        # A task without the option gives every agent the same team reward (Multi-Ant, spec
        # 4.4), so "local" and "global" are the same there.
        if "unknown" not in str(e) or "'local_ratio'" not in str(e):
            raise
    return mf.make(config.env, **runtime, **options)


def build_policy(config: TrainConfig, env: Any) -> nn.Module:
    """The scheme's policy (``madrl_fast.schemes``) for ``env``'s spaces and agent count."""
    return build_scheme_policy(
        config.scheme,
        config.policy,
        env.single_observation_space,
        env.single_action_space,
        env.num_agents,
        config.hidden,
    )


Baseline = LinearFeatureBaseline | MLPValueBaseline | PerAgentBaselines


def build_baseline(config: TrainConfig, env: Any) -> Baseline:
    """One baseline on agent rows (shared), one per agent (concurrent), or one on joint
    observations (centralized)."""
    space = env.single_observation_space
    if config.scheme == "centralized":
        space = joint_observation_space(space, env.num_agents)

    def one(seed: int) -> LinearFeatureBaseline | MLPValueBaseline:
        if config.baseline == "linear":
            return LinearFeatureBaseline()
        return MLPValueBaseline(math.prod(space.shape), seed=seed)

    if config.scheme == "concurrent":
        return PerAgentBaselines([one(seed_for(config.seed, j)) for j in range(env.num_agents)])
    return one(config.seed)


def baseline_state(baseline: Baseline) -> dict[str, Any]:
    """Everything a baseline needs to continue exactly (tensors and Python scalars only)."""
    if isinstance(baseline, PerAgentBaselines):
        return {"kind": "per_agent", "agents": [baseline_state(b) for b in baseline.baselines]}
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


def load_baseline_state(baseline: Baseline, state: dict[str, Any]) -> None:
    if isinstance(baseline, PerAgentBaselines):
        for b, agent_state in zip(baseline.baselines, state["agents"], strict=True):
            load_baseline_state(b, agent_state)
        return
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


def _bar_postfix(row: dict[str, Any]) -> str:
    g, r = row["global_return"], row["return"]
    ret = "n/a" if math.isnan(g) else f"{g:.2f}"
    train_ret = "n/a" if math.isnan(r) else f"{r:.2f}"
    return f"{row['agent_steps_per_s']:,.0f} agent-steps/s, global {ret}, train {train_ret}"


def train(config: TrainConfig) -> dict[str, Any]:
    """Runs (or resumes) a TRPO run; returns ``{"run_dir", "iteration", "agent_steps",
    "stop_reason", "eval"}`` (``stop_reason``: "iterations" or "time_budget")."""
    session_start = time.perf_counter()
    config = _resolve_resume(config)
    run_dir = Path(config.run_dir) if config.run_dir else _default_run_dir(config)
    ckpt_path = run_dir / "checkpoint.pt"
    checkpoint = None
    if config.resume is not None:
        checkpoint = torch.load(ckpt_path, weights_only=True)
        if checkpoint.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{ckpt_path}: unsupported checkpoint format")
    elif ckpt_path.exists():
        raise FileExistsError(f"{run_dir} already holds a run; pass resume={str(run_dir)!r}")
    run_dir.mkdir(parents=True, exist_ok=True)

    env = make_env(config, config.num_envs, config.seed)
    threads = torch.get_num_threads()
    if config.torch_threads:
        torch.set_num_threads(config.torch_threads)
    try:
        return _train(config, env, run_dir, checkpoint, session_start)
    finally:
        torch.set_num_threads(threads)  # a process-wide setting: leave it as found
        env.close()


class _StepHook:
    """``collect``'s ``on_step``: episode statistics, and episode starts for a recurrent actor."""

    def __init__(self, actor: TorchPolicy) -> None:
        self.actor = actor
        self.stats = _EpisodeStats()

    def __call__(self, t: int, info: dict[str, Any]) -> None:
        self.stats(t, info)
        self.actor.reset(info["_episode"])


def _sequence_batch(
    buffer: RolloutBuffer, carry: dict[str, torch.Tensor]
) -> dict[str, torch.Tensor]:
    """The recurrent policy's inputs for the whole buffer, reconstructed from what the actor
    saw: each step's previous action is the buffer's previous row (the carried one at row 0),
    and an episode starts after every end (at row 0: where the actor had a reset pending)."""
    actions = torch.from_numpy(buffer.actions)  # (T, E, A, ...)
    prev = torch.cat([carry["prev_action"][None].to(actions.dtype), actions[:-1]])
    ends = torch.from_numpy(buffer.dones)  # (T, E)
    starts = torch.cat([carry["pending_reset"][None], ends[:-1]])  # (T, E)
    A = buffer.n_agents
    return {
        "obs": torch.from_numpy(buffer.obs),
        "prev_actions": prev,
        "starts": starts[:, :, None].expand(-1, -1, A),
        "initial_state": carry["state"],
    }


def _trpo_update(
    config: TrainConfig,
    policy: nn.Module,
    trpo_config: TRPOConfig,
    buffer: RolloutBuffer,
    advantages: np.ndarray,
    carry: dict[str, torch.Tensor] | None,
) -> tuple[dict[str, Any], float]:
    """The scheme's TRPO step on this buffer; returns (metrics of the step, entropy before it).

    ``advantages``: (T, E, A) per agent-step, or (T, E, 1) for ``centralized``.
    """
    T, E, A = buffer.T, buffer.num_envs, buffer.n_agents
    recurrent = policy.recurrent
    if recurrent:  # sequences over the whole buffer: batch shape (T, E, A)
        batch: Any = _sequence_batch(buffer, carry)
        lead: tuple[int, ...] = (T, E)

        def per_agent(net: nn.Module, b: Any) -> Any:
            return net(**b)

    else:  # independent steps: batch shape (T * E, A)
        batch = torch.from_numpy(buffer.obs.reshape(T * E, A, *buffer.obs_shape))
        lead = (T * E,)

        def per_agent(net: nn.Module, b: Any) -> Any:
            return net(b)

    actions = torch.from_numpy(buffer.actions.reshape(*lead, A, *buffer.action_shape))
    old_log_probs = torch.from_numpy(buffer.log_probs.reshape(*lead, A))
    adv = torch.from_numpy(advantages.astype(np.float32))
    with torch.no_grad():
        entropy = per_agent(policy, batch).entropy().mean().item()

    if config.scheme == "concurrent":
        step = grouped_trpo_step(
            policy, per_agent, batch, actions, adv.reshape(*lead, A), old_log_probs, trpo_config
        )
        accepted = step["accepted"]
        return {
            "kl": step["kl_max"],
            "surrogate_improvement": step["improvement_mean"],
            "line_search": "accepted" if accepted == A else f"accepted {accepted}/{A}",
            "backtracks": max(step["backtracks"]),
        }, entropy

    if config.scheme == "centralized":  # the joint policy: product over the agent axis

        def dist_fn(net: nn.Module, b: Any) -> Any:
            return Independent(per_agent(net, b), 1)

        step = trpo_step(
            policy,
            dist_fn,
            batch,
            actions,
            adv.reshape(lead),
            old_log_probs.sum(dim=-1),
            trpo_config,
        )
    else:  # shared: agents are batch rows
        step = trpo_step(
            policy, per_agent, batch, actions, adv.reshape(*lead, A), old_log_probs, trpo_config
        )
    return {
        "kl": step["kl"],
        "surrogate_improvement": step["improvement"],
        "line_search": step["status"],
        "backtracks": step["backtracks"],
    }, entropy


def _standardize(scheme: str, advantages: np.ndarray) -> np.ndarray:
    """Over the whole batch, or per agent for ``concurrent`` (each agent's own learner)."""
    if scheme != "concurrent":
        return standardize(advantages)
    mean = advantages.mean(axis=(0, 1), keepdims=True)
    return (advantages - mean) / (advantages.std(axis=(0, 1), keepdims=True) + 1e-8)


def _train(
    config: TrainConfig,
    env: Any,
    run_dir: Path,
    checkpoint: dict[str, Any] | None,
    session_start: float,
) -> dict[str, Any]:
    E, A = env.num_envs, env.num_agents
    T = rollout_steps(config.scheme, config.batch_size, E, A)
    reset_every = resolve_env_reset_every(config, env, T)
    action_space = env.single_action_space

    torch.manual_seed(config.seed)  # policy initialisation, then action sampling
    policy = build_policy(config, env)
    baseline = build_baseline(config, env)
    trpo_config = TRPOConfig(
        max_kl=config.max_kl, cg_iters=config.cg_iters, cg_damping=config.cg_damping, fvp=config.fvp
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
        actor.load_carry_state(checkpoint["actor_carry"])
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
    # purge_step drops events a killed run logged past its checkpoint.
    writer = SummaryWriter(
        str(run_dir / "tensorboard"), purge_step=iteration + 1 if checkpoint else None
    )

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
            "actor_carry": actor.carry_state(),  # recurrent state; None for feed-forward
            "config": json.dumps(dataclasses.asdict(config), default=_json_default),
        }

    budget_s = math.inf if config.time_budget_minutes is None else 60 * config.time_budget_minutes
    last_iteration_s = 0.0
    stop_reason = "iterations"
    saved_at = iteration if checkpoint is not None else -1
    bar = tqdm(
        total=config.iterations,
        initial=iteration,
        disable=not config.progress,
        unit="it",
        dynamic_ncols=True,
        desc=f"{config.scheme}-{config.policy} {config.env}",
    )
    try:
        while iteration < config.iterations:
            if time.perf_counter() - session_start + last_iteration_s > budget_s:
                stop_reason = "time_budget"
                break
            t_start = time.perf_counter()
            if iteration % reset_every == 0:
                obs, _ = env.reset(seed=seed_for(config.seed, TRAIN_SEED_KEY, iteration))
                action_log, time_offset = [], np.zeros(E, np.int64)
                actor.reset(None)

            # 1. Sample T steps of every env.
            carry = None
            if policy.recurrent:
                if actor.state is None:
                    actor.reset_carry(E, A)
                carry = actor.carry_state()  # what the actor starts this buffer from
            hook = _StepHook(actor)
            obs = collect(env, actor.act, buffer, obs, on_step=hook)
            sample_s = time.perf_counter() - t_start
            action_log.append(buffer.actions.astype(_action_log_dtype(action_space)))

            # 2. Advantages with the baseline as fitted on the previous batches.
            view = learner_view(config.scheme, buffer)  # per agent-step, or joint per env-step
            G = view.n_agents
            t_index = episode_time_index(buffer.terminated, buffer.truncated, time_offset)
            obs_rows = flat(view.obs)  # (T * E * G, *obs_shape)
            t_rows = flat(t_index, G)
            values = baseline.predict(obs_rows, t_rows).reshape(T, E, G)
            next_values = bootstrap_values(
                view, baseline.predict, t_index, config.bootstrap_truncation
            )
            advantages, _ = gae(
                view.rewards,
                values,
                next_values,
                buffer.terminated,
                buffer.truncated,
                config.gamma,
                config.gae_lambda,
                config.bootstrap_truncation,
            )
            advantages = _standardize(config.scheme, advantages)  # (T, E, G)

            # 3. The scheme's TRPO step.
            step, entropy = _trpo_update(config, policy, trpo_config, buffer, advantages, carry)

            # 4. Refit the baseline on discounted reward-to-go.  The buffer's end is no episode
            # end: episodes still running there continue from V(last_obs), as in GAE.
            returns = discounted_returns(
                view.rewards,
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
                **hook.stats.row(),
                **step,
                "entropy": entropy,
                "baseline_mse": baseline_mse,
            }
            metrics.append(row)
            _log_scalars(writer, row)
            last_iteration_s = loop_s
            bar.update(1)
            bar.set_postfix_str(_bar_postfix(row), refresh=False)
            if iteration % config.log_every == 0 or iteration == config.iterations:
                bar.write(_progress(row, config.iterations))
    finally:
        bar.close()

    if saved_at != iteration:
        save_checkpoint(run_dir / "checkpoint.pt", make_checkpoint(wall_time))

    # Final evaluation on fresh envs: complete episodes, global return (spec 5.8).
    episodes = config.eval_episodes
    eval_seed = seed_for(config.seed, EVAL_SEED_KEY)
    with make_env(config, min(episodes, MAX_EVAL_ENVS)) as eval_env:
        result = evaluate_all(eval_env, policy, episodes, eval_seed, config.eval_deterministic)
    result.update(iteration=iteration, agent_steps=agent_steps, stop_reason=stop_reason)
    write_json(run_dir / "eval.json", result)
    for name in ("policy", "heuristic", "random"):
        if result.get(name) is not None:
            writer.add_scalar(f"eval/{name}_mean_return", result[name]["mean_return"], iteration)
    writer.close()
    plot_learning_curve(run_dir / "metrics.csv", run_dir / "learning_curve.png", result)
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


def _log_scalars(writer: SummaryWriter, row: dict[str, Any]) -> None:
    """Every numeric metric of an iteration as ``train/<name>`` at step ``iteration``."""
    step = int(row["iteration"])
    for key, value in row.items():
        if key != "iteration" and isinstance(value, int | float) and math.isfinite(value):
            writer.add_scalar(f"train/{key}", value, step)


def plot_learning_curve(
    metrics_path: Path, out_path: Path, result: dict[str, Any] | None = None
) -> None:
    """PNG of the per-iteration mean global return against agent-steps and wall time, with the
    final evaluation (trained, heuristic, random) as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    rows = read_metrics(metrics_path)
    steps = np.array([r["agent_steps"] for r in rows])
    clock = np.array([r["wall_time_s"] for r in rows]) / 60.0
    returns = np.array([r["global_return"] for r in rows])
    ok = np.isfinite(returns)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, x, label in ((axes[0], steps, "agent-steps"), (axes[1], clock, "wall time (min)")):
        ax.plot(x[ok], returns[ok], lw=1.2, label="training episodes")
        for name, style in (("policy", "-"), ("heuristic", "--"), ("random", ":")):
            r = (result or {}).get(name)
            if r is not None:
                ax.axhline(r["mean_return"], ls=style, c="k", lw=0.8, label=f"eval: {name}")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean global return")
    axes[0].legend(fontsize=8)
    fig.suptitle(out_path.parent.name)
    fig.tight_layout()
    data = io.BytesIO()
    fig.savefig(data, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(out_path, lambda f: f.write(data.getvalue()))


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
        elif f.name == "time_budget_minutes":
            parser.add_argument(flag, "--time-budget", type=hint, metavar="MINUTES", help=help_text)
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
