"""What PS-DQN and PS-DDPG share: the replay over agent rows, the iteration, counters, resume.

One iteration of an off-policy learner, as the runner drives it (``algos.base``):

1. the source collects ``collect_steps`` steps of every env with the exploring actor
   (``actor("stochastic")``), i.e. ``collect_steps * num_envs * n_agents`` agent rows;
2. ``update(batch)`` appends every row to the replay (``madrl_fast.replay``: true next
   observations from ``final_obs`` at autoresets, truncation not termination);
3. once the replay holds ``learning_starts`` rows it makes ``collect_steps * updates_per_step``
   gradient steps (``updates_per_step`` is the ratio of gradient steps to steps of the vector
   env, each of which adds ``num_envs * n_agents`` rows; a fractional product carries over to
   the next iteration), each on ``batch_size`` rows drawn uniformly from the replay;
4. the exploration parameters follow (DQN's epsilon schedule).

The policy is therefore fixed during one collection of ``collect_steps`` steps: REF updates
after every env step, which ``collect_steps=1`` reproduces at the cost of one runner iteration
(metrics row, checkpoint) per step.

Resume: ``state_dict`` holds the networks, their targets, the optimisers, the counters, the
replay's sampling generator and, with ``save_replay``, the replay's filled rows (checkpoints
then grow to ``replay_size * bytes_per_row``; raise ``--checkpoint-every`` accordingly), so a
resumed run continues bit for bit.  Without ``save_replay`` (the default: a full Pursuit replay
is hundreds of MB, rewritten at every checkpoint) a resumed run starts from an empty replay and
makes no gradient steps until it holds ``learning_starts`` rows again; everything else
continues (counters, schedules, networks, optimisers).

Throughput columns: ``env_steps_per_s`` and ``gradient_steps_per_s`` count the iteration's env
steps (``num_envs`` per step of the vector env) and gradient steps over the wall time since the
previous ``update`` returned, i.e. the whole loop (collection, update and the runner's
checkpoint and logging of the previous iteration); the first iteration of a session counts its
collection and update only.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import nn

from madrl_fast import timing
from madrl_fast.actors import TorchActor
from madrl_fast.algos.base import EnvSpec, LearnerConfig, is_int
from madrl_fast.replay import ReplayBuffer, ReplaySample
from madrl_fast.seeding import REPLAY_SEED_KEY, seed_for
from madrl_fast.sources.batch import Batch

OFF_POLICY_METRICS = (
    "replay_size",  # rows in the replay after this iteration's collection
    "gradient_steps",  # gradient steps so far
    "env_steps",  # env steps so far (num_envs per step of the vector env)
    "env_steps_per_s",  # this iteration, whole loop (module docstring)
    "gradient_steps_per_s",  # this iteration, whole loop
)


@dataclass
class OffPolicyConfig(LearnerConfig):
    """Settings of the replay and the iteration, common to PS-DQN and PS-DDPG."""

    hidden: tuple[int, ...] = (400, 300)
    """Hidden layer widths (ReLU) of the networks (paper: 400-300)."""
    batch_size: int = 32
    """Replay rows per gradient step (paper: 32)."""
    gamma: float = 0.99
    """Discount."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this in the TD targets."""
    capacity: int = 500_000
    """Replay capacity in agent rows (memory: capacity * bytes per row, see madrl_fast.replay)."""
    learning_starts: int = 10_000
    """Agent rows in the replay before the first gradient step (again after a resume without
    save_replay)."""
    collect_steps: int = 100
    """Steps of every env collected per iteration (one metrics row and checkpoint each)."""
    updates_per_step: float = 1.0
    """Gradient steps per step of the vector env (num_envs * n_agents rows)."""
    save_replay: bool = False
    """Save the replay's filled rows in every checkpoint (bit-for-bit resume, large
    checkpoints); without it a resumed run refills the replay first."""

    def __post_init__(self) -> None:
        self.hidden = tuple(self.hidden)  # JSON and argparse give lists
        checks = {
            "hidden": len(self.hidden) >= 1 and all(is_int(h) and h >= 1 for h in self.hidden),
            "batch_size": is_int(self.batch_size) and self.batch_size >= 1,
            "gamma": 0.0 <= self.gamma <= 1.0,
            "reward_scale": math.isfinite(self.reward_scale),
            "capacity": is_int(self.capacity) and self.capacity >= 1,
            "learning_starts": is_int(self.learning_starts) and self.learning_starts >= 0,
            "collect_steps": is_int(self.collect_steps) and self.collect_steps >= 1,
            "updates_per_step": math.isfinite(self.updates_per_step) and self.updates_per_step >= 0,
        }
        checks.update(self._checks())
        for name, ok in checks.items():
            if not ok:
                raise ValueError(
                    f"{type(self).__name__}.{name}: invalid value {getattr(self, name)!r}"
                )

    def _checks(self) -> dict[str, bool]:
        """The subclass's own field checks (name -> valid)."""
        return {}

    def check(self, spec: EnvSpec) -> None:
        if self.capacity < self.learning_starts:
            raise ValueError(
                f"{type(self).__name__}.capacity ({self.capacity}) is below learning_starts "
                f"({self.learning_starts}): learning would never start"
            )


def obs_dim(spec: EnvSpec) -> int:
    """The networks read the observation flattened (an image layout works, as a vector)."""
    return math.prod(spec.observation_space.shape)


def polyak_update(target: list[torch.Tensor], online: list[torch.Tensor], tau: float) -> None:
    """``target <- target + tau * (online - target)`` for two parameter lists (``tau = 1``: a
    copy), one fused call each."""
    with torch.no_grad():
        if tau == 1.0:
            torch._foreach_copy_(target, online)
        else:
            torch._foreach_lerp_(target, online, tau)


class NetPolicy(nn.Module):
    """A network as a scheme-style policy for ``TorchActor``: ``obs[E, A, ...] ->
    head(net(obs))``, ``head`` a distribution-like wrapper of the network's output."""

    recurrent = False

    def __init__(self, net: nn.Module, head: Any) -> None:
        super().__init__()
        self.net, self.head = net, head

    def forward(self, obs: torch.Tensor) -> Any:
        return self.head(self.net(obs))


class OffPolicyLearner:
    """The iteration of module docstring; a subclass supplies the networks
    (``_networks_state``), one gradient step (``_gradient_step``) and its exploring actor."""

    config_class: ClassVar[type[LearnerConfig]]
    metric_fields: ClassVar[tuple[str, ...]]
    config: OffPolicyConfig

    def __init__(self, config: OffPolicyConfig, spec: EnvSpec, seed: int) -> None:
        config.check(spec)
        self.config = config
        self.spec = spec
        self.replay = ReplayBuffer.for_spaces(
            config.capacity,
            spec.observation_space,
            spec.action_space,
            seed_for(seed, REPLAY_SEED_KEY),
        )
        self.env_steps = 0
        self.gradient_steps = 0
        self.iterations = 0
        self._update_credit = 0.0  # fractional gradient steps carried to the next iteration
        self._last_update_end: float | None = None  # wall clock; not saved

    # -- to supply ---------------------------------------------------------------------------
    def _gradient_step(self, sample: ReplaySample) -> dict[str, torch.Tensor]:
        """One gradient step on a replay minibatch; returns its scalar statistics."""
        raise NotImplementedError

    def _networks_state(self) -> dict[str, Any]:
        raise NotImplementedError

    def _load_networks_state(self, state: dict[str, Any]) -> None:
        raise NotImplementedError

    def _exploring_actor(self) -> TorchActor:
        raise NotImplementedError

    def _exploration_metrics(self) -> dict[str, Any]:
        """The exploration parameters the batch was collected with."""
        return {}

    def _after_update(self) -> None:
        """Called at the end of ``update`` and ``load_state_dict`` (exploration schedules)."""

    # -- the protocol ------------------------------------------------------------------------
    def steps_per_iteration(self, num_envs: int) -> int:
        return self.config.collect_steps

    def actor(self, mode: str = "stochastic") -> TorchActor:
        """``stochastic``: the exploring actor (collection); ``deterministic``: the greedy or
        noise-free policy (evaluation with ``--eval-deterministic``)."""
        if mode == "stochastic":
            return self._exploring_actor()
        if mode == "deterministic":
            return TorchActor(self.policy, self.spec.action_space, "deterministic")
        raise ValueError(f"mode must be 'stochastic' or 'deterministic', got {mode!r}")

    @property
    def policy(self) -> nn.Module:
        raise NotImplementedError

    def learning(self) -> bool:
        """Whether the replay holds enough rows for gradient steps."""
        return self.replay.size >= max(1, self.config.learning_starts)

    def update(self, batch: Batch) -> dict[str, Any]:
        start = time.perf_counter()
        config, buffer = self.config, batch.buffer
        exploration = self._exploration_metrics()
        with timing.section("update/replay_append"):
            self.replay.add_rollout(buffer)
        self.env_steps += buffer.T * buffer.num_envs
        n_updates = 0
        if self.learning():
            self._update_credit += buffer.T * config.updates_per_step
            n_updates = int(self._update_credit)
            self._update_credit -= n_updates
        sums: dict[str, torch.Tensor] = {}
        section = timing.section
        for _ in range(n_updates):
            with section("update/replay_sample"):
                sample = self.replay.sample(config.batch_size)
            with section("update/gradient_step"):
                stats = self._gradient_step(sample)
            self.gradient_steps += 1
            for key, value in stats.items():
                sums[key] = sums[key] + value if key in sums else value
        self.iterations += 1
        self._after_update()
        end = time.perf_counter()
        if self._last_update_end is None:
            seconds = batch.sample_seconds + (end - start)
        else:
            seconds = end - self._last_update_end
        self._last_update_end = end
        means = {key: float(value) / n_updates for key, value in sums.items()}
        row = {name: means.get(name, math.nan) for name in self._step_metric_names()}
        return {
            **row,
            **exploration,
            "replay_size": self.replay.size,
            "gradient_steps": self.gradient_steps,
            "env_steps": self.env_steps,
            "env_steps_per_s": buffer.T * buffer.num_envs / seconds,
            "gradient_steps_per_s": n_updates / seconds,
        }

    def _step_metric_names(self) -> tuple[str, ...]:
        """The metric fields averaged over the iteration's gradient steps (NaN without any)."""
        exploration = set(self._exploration_metrics())
        return tuple(
            f for f in self.metric_fields if f not in OFF_POLICY_METRICS and f not in exploration
        )

    def state_dict(self) -> dict[str, Any]:
        return {
            "networks": self._networks_state(),
            "replay": self.replay.state_dict(include_rows=self.config.save_replay),
            "counters": {
                "env_steps": self.env_steps,
                "gradient_steps": self.gradient_steps,
                "iterations": self.iterations,
                "update_credit": self._update_credit,
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._load_networks_state(state["networks"])
        self.replay.load_state_dict(state["replay"])
        counters = state["counters"]
        self.env_steps = int(counters["env_steps"])
        self.gradient_steps = int(counters["gradient_steps"])
        self.iterations = int(counters["iterations"])
        self._update_credit = float(counters["update_credit"])
        self._last_update_end = None
        self._after_update()
