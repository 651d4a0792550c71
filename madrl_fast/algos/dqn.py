"""PS-DQN: one Q-network shared by every agent, trained from one replay of agent rows (spec 5.6).

``python -m madrl_fast.train --algo dqn --env pursuit ...``; every :class:`DQNConfig` field is a
flag.  Discrete actions only (``check`` refuses a Box task: use ``--algo ddpg``).

* Network: the flattened observation -> 400 -> 300 (ReLU) -> one Q-value per action (spec 5.3).
  The agent index the env appends to its observation (spec 5.1) lets the shared network tell
  the agents apart.
* Iteration, replay, resume, throughput: ``madrl_fast.algos.offpolicy``.
* Loss: Huber (smooth L1, threshold 1) between ``Q(o, a)`` and the TD target ::

      y = reward_scale * r + gamma * (1 - terminated) * Q_target(o', a*)
      a* = argmax_a Q(o', a)          (double DQN, the default)
      a* = argmax_a Q_target(o', a)   (double=False: the classic max)

  ``o'`` is the true next observation (``final_obs`` where an env autoreset); a ``max_cycles``
  truncation bootstraps, only a termination does not.  Adam (lr 1e-3, paper), gradients
  clipped to ``max_grad_norm``.
* Target network: every ``target_update_every`` gradient steps ``target <- target + tau *
  (online - target)``; ``tau = 1`` (default) is the classic hard copy, ``target_update_every =
  1`` with a small ``tau`` the soft (Polyak) update.
* Exploration: ``actor("stochastic")`` is epsilon-greedy with epsilon annealed linearly from
  ``epsilon_start`` to ``epsilon_end`` over the first ``epsilon_decay_steps`` env steps (spec
  5.6: 1.0 to 0.05), constant within an iteration and shared by every agent, drawn from torch's
  generator (saved in the runner's checkpoint).  ``actor("deterministic")`` is the greedy policy
  (``--eval-deterministic``); the runner's default stochastic evaluation plays the current
  epsilon.
"""

from __future__ import annotations

import copy
import math
import weakref
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from madrl_fast.actors import TorchActor
from madrl_fast.algos.base import EnvSpec, LearnerConfig, is_int
from madrl_fast.algos.offpolicy import (
    OFF_POLICY_METRICS,
    NetPolicy,
    OffPolicyConfig,
    OffPolicyLearner,
    obs_dim,
    polyak_update,
)
from madrl_fast.nets import mlp
from madrl_fast.replay import ReplaySample


@dataclass
class DQNConfig(OffPolicyConfig):
    """PS-DQN settings (defaults: the paper's Pursuit experiment where it states them)."""

    capacity: int = 200_000
    """Replay capacity in agent rows (memory: capacity * bytes per row, see madrl_fast.replay)."""
    lr: float = 1e-3
    """Adam learning rate (paper: 1e-3)."""
    double: bool = True
    """Double DQN: the online network picks the next action, the target network values it."""
    target_update_every: int = 1000
    """Gradient steps between target-network updates."""
    tau: float = 1.0
    """Target update fraction (1 = hard copy; with target_update_every 1, e.g. 0.005 = soft)."""
    epsilon_start: float = 1.0
    """Exploration epsilon at the first env step."""
    epsilon_end: float = 0.05
    """Exploration epsilon after the decay (spec 5.6: 1.0 -> 0.05)."""
    epsilon_decay_steps: int = 500_000
    """Env steps (num_envs per step of the vector env) of the linear epsilon decay."""
    max_grad_norm: float = 10.0
    """Gradient-norm clip of each step (0 = none)."""

    def _checks(self) -> dict[str, bool]:
        return {
            "lr": self.lr > 0,
            "target_update_every": is_int(self.target_update_every)
            and self.target_update_every >= 1,
            "tau": 0.0 < self.tau <= 1.0,
            "epsilon_start": 0.0 <= self.epsilon_start <= 1.0,
            "epsilon_end": 0.0 <= self.epsilon_end <= 1.0,
            "epsilon_decay_steps": is_int(self.epsilon_decay_steps)
            and self.epsilon_decay_steps >= 0,
            "max_grad_norm": self.max_grad_norm >= 0,
        }

    def check(self, spec: EnvSpec) -> None:
        if not isinstance(spec.action_space, gym.spaces.Discrete):
            raise ValueError(
                f"DQN needs Discrete actions, the task has {spec.action_space}; use --algo ddpg "
                "for continuous actions"
            )
        super().check(spec)

    def epsilon(self, env_steps: int) -> float:
        """The scheduled epsilon after ``env_steps`` env steps."""
        if self.epsilon_decay_steps == 0:
            return self.epsilon_end
        frac = min(1.0, env_steps / self.epsilon_decay_steps)
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)


class Greedy:
    """What ``TorchActor`` plays for a Q-network: ``mode`` is ``argmax_a Q`` (ties: the first
    action); ``sample`` is the same, and the log-probabilities are 0 (DQN has no policy
    distribution; epsilon-greedy draws are the actor's)."""

    def __init__(self, q: Tensor) -> None:
        self.q = q

    @property
    def mode(self) -> Tensor:
        return self.q.argmax(dim=-1)

    def sample(self) -> Tensor:
        return self.mode

    def log_prob(self, actions: Tensor) -> Tensor:
        return torch.zeros(actions.shape, dtype=torch.float32)


class QNetwork(nn.Module):
    """``obs[..., *obs_shape] -> Q[..., n_actions]``: a ReLU MLP on the flattened observation."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int, hidden: tuple[int, ...]):
        super().__init__()
        self.obs_shape = tuple(obs_shape)
        self.net = mlp(math.prod(self.obs_shape), hidden, "relu", n_actions)

    def forward(self, obs: Tensor) -> Tensor:
        lead = obs.shape[: obs.dim() - len(self.obs_shape)]
        return self.net(obs.reshape(*lead, -1))


class GreedyPolicy(NetPolicy):
    """The Q-network as a scheme-style policy for ``TorchActor``: ``obs[E, A, ...] -> Greedy``."""

    def __init__(self, q: QNetwork) -> None:
        super().__init__(q, Greedy)


def td_targets(
    rewards: Tensor,
    terminated: Tensor,
    next_q_target: Tensor,
    next_q_online: Tensor | None,
    gamma: float,
    reward_scale: float = 1.0,
) -> Tensor:
    """``reward_scale * r + gamma * (1 - terminated) * Q_target(o', a*)`` per row (module
    docstring); ``next_q_online`` given: double DQN's ``a* = argmax Q_online(o')``, else
    ``a* = argmax Q_target(o')``.

    Args:
        rewards: (B,) float; terminated: (B,) bool.
        next_q_target, next_q_online: (B, n_actions) at the true next observations.
    """
    if next_q_online is None:
        next_value = next_q_target.max(dim=-1).values
    else:
        best = next_q_online.argmax(dim=-1, keepdim=True)
        next_value = next_q_target.gather(-1, best).squeeze(-1)
    return reward_scale * rewards + gamma * (~terminated).to(next_value.dtype) * next_value


class DQNLearner(OffPolicyLearner):
    """PS-DQN (``algos.base.Learner``)."""

    config_class: ClassVar[type[LearnerConfig]] = DQNConfig
    metric_fields: ClassVar[tuple[str, ...]] = (
        "loss",  # mean Huber loss of the iteration's gradient steps (nan before learning)
        "epsilon",  # exploration epsilon this iteration's batch was collected with
        "q_mean",  # mean Q(o, a) of the sampled rows
        "target_mean",  # mean TD target of the sampled rows
        *OFF_POLICY_METRICS,
    )
    config: DQNConfig

    def __init__(self, config: DQNConfig, spec: EnvSpec, seed: int) -> None:
        super().__init__(config, spec, seed)
        self.q = QNetwork(spec.observation_space.shape, int(spec.action_space.n), config.hidden)
        self.target = copy.deepcopy(self.q).requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=config.lr, fused=True)
        self._q_params, self._target_params = (
            list(self.q.parameters()),
            list(self.target.parameters()),
        )
        self._policy = GreedyPolicy(self.q)
        self._explorers: weakref.WeakSet[TorchActor] = weakref.WeakSet()
        self.obs_dim = obs_dim(spec)

    @property
    def policy(self) -> nn.Module:
        return self._policy

    @property
    def epsilon(self) -> float:
        return self.config.epsilon(self.env_steps)

    def _exploring_actor(self) -> TorchActor:
        actor = TorchActor(self._policy, self.spec.action_space, "epsilon_greedy", self.epsilon)
        self._explorers.add(actor)  # its epsilon follows the schedule (_after_update)
        return actor

    def _after_update(self) -> None:
        for actor in self._explorers:
            actor.epsilon = self.epsilon

    def _exploration_metrics(self) -> dict[str, Any]:
        return {"epsilon": self.epsilon}

    def targets(self, rewards: Tensor, next_obs: Tensor, terminated: Tensor) -> Tensor:
        """TD targets of replay rows with the current networks (``td_targets``)."""
        config = self.config
        with torch.no_grad():
            next_q_target = self.target(next_obs)
            next_q_online = self.q(next_obs) if config.double else None
            return td_targets(
                rewards, terminated, next_q_target, next_q_online, config.gamma, config.reward_scale
            )

    def _gradient_step(self, sample: ReplaySample) -> dict[str, Tensor]:
        config = self.config
        obs = torch.from_numpy(sample.obs)
        actions = torch.from_numpy(sample.actions)
        y = self.targets(
            torch.from_numpy(sample.rewards),
            torch.from_numpy(sample.next_obs),
            torch.from_numpy(sample.terminated),
        )
        q = self.q(obs).gather(-1, actions[:, None]).squeeze(-1)
        loss = F.smooth_l1_loss(q, y)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.max_grad_norm > 0:
            nn.utils.clip_grad_norm_(self._q_params, config.max_grad_norm)
        self.optimizer.step()
        if (self.gradient_steps + 1) % config.target_update_every == 0:
            polyak_update(self._target_params, self._q_params, config.tau)
        return {"loss": loss.detach(), "q_mean": q.detach().mean(), "target_mean": y.mean()}

    def _networks_state(self) -> dict[str, Any]:
        return {
            "q": self.q.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
        }

    def _load_networks_state(self, state: dict[str, Any]) -> None:
        self.q.load_state_dict(state["q"])
        self.target.load_state_dict(state["target"])
        # Optimizer.load_state_dict keeps the given tensors: copy them, or a state taken from a
        # live learner would share its moment estimates with it.
        self.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))


__all__ = ["DQNConfig", "DQNLearner", "Greedy", "GreedyPolicy", "QNetwork", "td_targets"]
