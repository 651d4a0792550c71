"""PS-TRPO: the TRPO learner (paper Algorithm 1, spec 5.2 and 5.4) over the three schemes.

``python -m madrl_fast.train --algo trpo ...`` (the default); every :class:`TRPOConfig` field is
a flag.  One ``update(batch)``, on ``T`` collected steps of every env:

1. predict the baseline on the batch *before* refitting it, GAE(γ, λ), standardise (over the
   whole batch, or per agent for ``concurrent``);
2. the TRPO step of the scheme (``madrl_fast.schemes``, ``algos.trpo_step``): ``shared`` pools
   every agent-step into one batch; ``concurrent`` gives each agent's weights its own trust
   region (``grouped_trpo_step``); ``centralized`` steps the joint (factored) policy on
   env-steps with the team-mean reward.  Recurrent policies are unrolled over the whole
   ``(T, E, A)`` buffer from the carried state, with the episode starts inside it resetting it;
3. refit the baseline on the discounted returns (the linear baseline sees each row's time step
   within its episode, which the batch carries).

``T = ceil(batch_size / (num_envs * n_agents))`` for ``shared`` (the batch counts agent-steps),
``ceil(batch_size / num_envs)`` for ``concurrent`` and ``centralized`` (env steps, spec 5.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from torch import nn
from torch.distributions import Independent

from madrl_fast import timing
from madrl_fast.actors import TorchActor
from madrl_fast.algos.base import EnvSpec, LearnerConfig, is_int
from madrl_fast.algos.trpo_step import (
    FVP_METHODS,
    TRPOStepConfig,
    grouped_trpo_step,
    trpo_step,
)
from madrl_fast.baselines import LinearFeatureBaseline, MLPValueBaseline, PerAgentBaselines
from madrl_fast.rollout import (
    RolloutBuffer,
    bootstrap_values,
    discounted_returns,
    flat,
    gae,
    standardize,
)
from madrl_fast.schemes import (
    SCHEMES,
    build_scheme_policy,
    joint_observation_space,
    learner_view,
    rollout_steps,
)
from madrl_fast.seeding import CG_SUBSAMPLE_KEY, seed_for
from madrl_fast.sources.batch import Batch

Baseline = LinearFeatureBaseline | MLPValueBaseline | PerAgentBaselines


@dataclass
class TRPOConfig(LearnerConfig):
    """PS-TRPO settings (defaults: the paper's Pursuit experiment, spec 5.4)."""

    scheme: Literal["shared", "concurrent", "centralized"] = "shared"
    """Multi-agent scheme: one shared policy, one policy per agent, or one joint policy."""
    policy: Literal["mlp", "cnn", "gru"] = "mlp"
    """Policy network ("cnn" needs an image obs_layout; "gru" is a GRU-32 on [obs, prev action])."""
    hidden: tuple[int, ...] = (100, 50, 25)
    """Hidden layer widths of the policy (for "gru": its feature MLP before the GRU)."""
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
    max_kl: float = 0.01
    """TRPO trust-region radius on the mean KL."""
    cg_iters: int = 10
    """Conjugate-gradient iterations."""
    cg_damping: float = 1e-5
    """Damping of the Fisher-vector product."""
    fvp: Literal["autograd", "gauss_newton", "finite_difference"] = "autograd"
    """Fisher-vector products: double backprop of the KL (default), Gauss-Newton J^T M J v
    (the same matrix at the old policy in fewer passes: conjugate gradient 1.45x faster, the
    whole loop 1.3-1.5x, on Pursuit's paper batch; opt-in, as its other round-off, amplified by
    conjugate gradient, changes the learning results), or finite differences (REF's GRU path)."""
    cg_subsample: float = 1.0
    """Fraction of the batch the Fisher-vector products (conjugate gradient) use, as rllab's
    subsample_factor; 1 = all (default). Rows (feed-forward) or envs (recurrent) are drawn
    without replacement each iteration from the learner's own generator; gradient and line
    search still use the whole batch. Opt-in: it changes the learning results."""
    sampler: Literal["multinomial", "inverse_cdf"] = "multinomial"
    """How the collecting actor draws Discrete actions: torch.multinomial (default, as
    Categorical.sample) or an inverse-CDF draw (opt-in; faster, other draws)."""

    def __post_init__(self) -> None:
        self.hidden = tuple(self.hidden)  # JSON and argparse give lists
        checks = {
            "batch_size": is_int(self.batch_size) and self.batch_size >= 1,
            "cg_iters": is_int(self.cg_iters) and self.cg_iters >= 1,
            "gamma": 0.0 <= self.gamma <= 1.0,
            "gae_lambda": 0.0 <= self.gae_lambda <= 1.0,
            "max_kl": self.max_kl > 0,
            "cg_damping": self.cg_damping >= 0,
            "baseline": self.baseline in ("linear", "mlp"),
            "policy": self.policy in ("mlp", "cnn", "gru"),
            "scheme": self.scheme in SCHEMES,
            "fvp": self.fvp in FVP_METHODS,
            "cg_subsample": 0.0 < self.cg_subsample <= 1.0,
            "sampler": self.sampler in ("multinomial", "inverse_cdf"),
            "hidden": all(is_int(h) and h >= 1 for h in self.hidden),
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"TRPOConfig.{name}: invalid value {getattr(self, name)!r}")
        if self.scheme == "concurrent" and self.cg_subsample < 1.0:
            raise ValueError(
                "TRPOConfig.cg_subsample: the concurrent scheme's per-agent step uses the whole "
                f"batch; got {self.cg_subsample!r} (use 1.0, or scheme 'shared'/'centralized')"
            )

    def check(self, spec: EnvSpec) -> None:
        shape = spec.observation_space.shape
        if self.policy == "cnn" and len(shape) != 3:
            raise ValueError(
                f"TRPOConfig.policy: 'cnn' needs image observations (H, W, C), the task gives "
                f"{shape}; choose an image layout (Pursuit: --env-option obs_layout=image_yx)"
            )
        if self.policy != "cnn" and len(shape) != 1:
            raise ValueError(
                f"TRPOConfig.policy: {self.policy!r} needs vector observations, the task gives "
                f"{shape}; use --policy cnn"
            )

    def step_config(self) -> TRPOStepConfig:
        return TRPOStepConfig(
            max_kl=self.max_kl,
            cg_iters=self.cg_iters,
            cg_damping=self.cg_damping,
            fvp=self.fvp,
            fvp_subsample=self.cg_subsample,
        )


class TRPOLearner:
    """PS-TRPO over one scheme (``algos.base.Learner``)."""

    config_class: ClassVar[type[LearnerConfig]] = TRPOConfig
    metric_fields: ClassVar[tuple[str, ...]] = (
        "kl",  # mean KL(old || new) of the TRPO step
        "surrogate_improvement",  # surrogate after - before
        "line_search",  # trpo_step status ("accepted", "line_search_failed", ...)
        "backtracks",  # line-search shrinks before the accepted point
        "entropy",  # mean policy entropy on the batch before the step
        "baseline_mse",  # baseline fit error on this batch's returns
    )

    def __init__(self, config: TRPOConfig, spec: EnvSpec, seed: int) -> None:
        config.check(spec)
        self.config = config
        self.spec = spec
        self._policy = build_scheme_policy(
            config.scheme,
            config.policy,
            spec.observation_space,
            spec.action_space,
            spec.n_agents,
            config.hidden,
        )
        self.baseline = self._build_baseline(seed)
        self.step_config = config.step_config()
        # Only --cg-subsample draws from it (the global generator drives the actions).
        self._subsample_generator = torch.Generator().manual_seed(seed_for(seed, CG_SUBSAMPLE_KEY))

    def _build_baseline(self, seed: int) -> Baseline:
        """One baseline on agent rows (shared), one per agent (concurrent), or one on joint
        observations (centralized)."""
        config, spec = self.config, self.spec
        space = spec.observation_space
        if config.scheme == "centralized":
            space = joint_observation_space(space, spec.n_agents)

        def one(baseline_seed: int) -> LinearFeatureBaseline | MLPValueBaseline:
            if config.baseline == "linear":
                return LinearFeatureBaseline()
            return MLPValueBaseline(math.prod(space.shape), seed=baseline_seed)

        if config.scheme == "concurrent":
            return PerAgentBaselines([one(seed_for(seed, j)) for j in range(spec.n_agents)])
        return one(seed)

    @property
    def policy(self) -> nn.Module:
        return self._policy

    def steps_per_iteration(self, num_envs: int) -> int:
        return rollout_steps(
            self.config.scheme, self.config.batch_size, num_envs, self.spec.n_agents
        )

    def actor(self, mode: str = "stochastic", **options: Any) -> TorchActor:
        if mode == "stochastic":
            options.setdefault("sampler", self.config.sampler)
        return TorchActor(self._policy, self.spec.action_space, mode, **options)

    def state_dict(self) -> dict[str, Any]:
        state = {"policy": self._policy.state_dict(), "baseline": self.baseline.state_dict()}
        if self.config.cg_subsample < 1.0:  # default runs' checkpoints stay as they were
            state["cg_subsample_generator"] = self._subsample_generator.get_state()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._policy.load_state_dict(state["policy"])
        self.baseline.load_state_dict(state["baseline"])
        if "cg_subsample_generator" in state:
            self._subsample_generator.set_state(state["cg_subsample_generator"])

    def update(self, batch: Batch) -> dict[str, Any]:
        config, buffer = self.config, batch.buffer
        T, E = buffer.T, buffer.num_envs
        # 1. Advantages with the baseline as fitted on the previous batches.
        view = learner_view(config.scheme, buffer)  # per agent-step, or joint per env-step
        G = view.n_agents
        t_index = batch.time_index
        with timing.section("update/advantages"):
            obs_rows = flat(view.obs)  # (T * E * G, *obs_shape)
            t_rows = flat(t_index, G)
            if isinstance(self.baseline, LinearFeatureBaseline):  # the fit reuses its features
                values = self.baseline.predict(obs_rows, t_rows, keep_features=True)
            else:
                values = self.baseline.predict(obs_rows, t_rows)
            values = values.reshape(T, E, G)
            next_values = bootstrap_values(
                view, self.baseline.predict, t_index, config.bootstrap_truncation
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
            advantages = self._standardize(advantages)  # (T, E, G)

        # 2. The scheme's TRPO step.
        with timing.section("update/policy_step"):
            step, entropy = self._trpo_update(buffer, advantages, batch.carry)

        # 3. Refit the baseline on discounted reward-to-go.  The buffer's end is no episode
        # end: episodes still running there continue from V(last_obs), as in GAE.
        with timing.section("update/baseline_fit"):
            returns = discounted_returns(
                view.rewards,
                buffer.terminated,
                buffer.truncated,
                config.gamma,
                tail_values=next_values[-1],
            )
            baseline_mse = self.baseline.fit(obs_rows, t_rows, flat(returns))
        return {**step, "entropy": entropy, "baseline_mse": baseline_mse}

    def _standardize(self, advantages: np.ndarray) -> np.ndarray:
        """Over the whole batch, or per agent for ``concurrent`` (each agent's own learner)."""
        if self.config.scheme != "concurrent":
            return standardize(advantages)
        mean = advantages.mean(axis=(0, 1), keepdims=True)
        return (advantages - mean) / (advantages.std(axis=(0, 1), keepdims=True) + 1e-8)

    def _trpo_update(
        self,
        buffer: RolloutBuffer,
        advantages: np.ndarray,
        carry: dict[str, torch.Tensor] | None,
    ) -> tuple[dict[str, Any], float]:
        """The scheme's TRPO step on this buffer; returns (metrics of the step, entropy before).

        ``advantages``: (T, E, A) per agent-step, or (T, E, 1) for ``centralized``.
        """
        policy, scheme = self._policy, self.config.scheme
        T, E, A = buffer.T, buffer.num_envs, buffer.n_agents
        if policy.recurrent:  # sequences over the whole buffer: batch shape (T, E, A)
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
        with torch.no_grad():  # π_old: its entropy, and the step's reference (one pass)
            old_dist = per_agent(policy, batch)
            entropy = old_dist.entropy().mean().item()
        subsample = self._subsample_sequences if policy.recurrent else self._subsample_rows

        if scheme == "concurrent":
            step = grouped_trpo_step(
                policy,
                per_agent,
                batch,
                actions,
                adv.reshape(*lead, A),
                old_log_probs,
                self.step_config,
            )
            accepted = step["accepted"]
            return {
                "kl": step["kl_max"],
                "surrogate_improvement": step["improvement_mean"],
                "line_search": "accepted" if accepted == A else f"accepted {accepted}/{A}",
                "backtracks": max(step["backtracks"]),
            }, entropy

        if scheme == "centralized":  # the joint policy: product over the agent axis

            def dist_fn(net: nn.Module, b: Any) -> Any:
                return Independent(per_agent(net, b), 1)

            step_adv, step_old = adv.reshape(lead), old_log_probs.sum(dim=-1)
            step_old_dist: Any = Independent(old_dist, 1)
        else:  # shared: agents are batch rows
            dist_fn, step_adv, step_old = per_agent, adv.reshape(*lead, A), old_log_probs
            step_old_dist = old_dist
        step = trpo_step(
            policy,
            dist_fn,
            batch,
            actions,
            step_adv,
            step_old,
            self.step_config,
            subsample_fn=subsample,
            old_dist=step_old_dist,
        )
        return {
            "kl": step["kl"],
            "surrogate_improvement": step["improvement"],
            "line_search": step["status"],
            "backtracks": step["backtracks"],
        }, entropy

    def _subsample_rows(self, batch: torch.Tensor, fraction: float) -> torch.Tensor:
        """``--cg-subsample``: a random share of the (T * E) step rows, every agent of each."""
        n = batch.shape[0]
        keep = max(1, round(fraction * n))
        rows = torch.randperm(n, generator=self._subsample_generator)[:keep]
        return batch[rows.sort().values]

    def _subsample_sequences(
        self, batch: dict[str, torch.Tensor], fraction: float
    ) -> dict[str, torch.Tensor]:
        """``--cg-subsample`` for recurrent policies: whole sequences of a share of the envs."""
        n = batch["obs"].shape[1]
        keep = max(1, round(fraction * n))
        envs = torch.randperm(n, generator=self._subsample_generator)[:keep].sort().values
        return {
            "obs": batch["obs"][:, envs],
            "prev_actions": batch["prev_actions"][:, envs],
            "starts": batch["starts"][:, envs],
            "initial_state": batch["initial_state"][envs],
        }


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
