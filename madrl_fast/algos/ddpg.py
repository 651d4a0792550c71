"""PS-DDPG: one actor and one critic shared by every agent, one replay of agent rows (spec 5.6).

``python -m madrl_fast.train --algo ddpg --env multiwalker ...``; every :class:`DDPGConfig` field
is a flag.  Box actions only (``check`` refuses a Discrete task: use ``--algo dqn``).

* Actor ``mu(o)``: the flattened observation -> 400 -> 300 (ReLU) -> ``tanh``, scaled to the
  action box ``low + (tanh + 1) / 2 * (high - low)`` (spec 5.3: 400-300, tanh output).
* Critic ``Q(o, a)``: observation -> 400 (ReLU), the action joins there -> 300 (ReLU) -> 1 (the
  DDPG paper's architecture: actions enter at the second hidden layer; with other ``hidden``
  widths the action joins at the last hidden layer's input).  The output layers of
  both start uniform in +-3e-3 (DDPG paper), the others Glorot-uniform (rllab).
* Iteration, replay, resume, throughput: ``madrl_fast.algos.offpolicy``.
* One gradient step on ``batch_size`` rows: the critic regresses (mean squared error, Adam lr
  ``critic_lr``) on ::

      y = reward_scale * r + gamma * (1 - terminated) * Q_target(o', mu_target(o'))

  with ``o'`` the true next observation (``final_obs`` at an autoreset; a truncation
  bootstraps); then the actor ascends ``Q(o, mu(o))`` (Adam lr ``actor_lr``) through the updated
  critic; then both targets move ``target <- target + tau * (online - target)``.
* Exploration (``actor("stochastic")``, :class:`OUNoiseActor` or ``TorchActor``'s ``noise``
  mode): ``mu(o)`` plus Ornstein-Uhlenbeck noise ``x <- x + ou_theta * (0 - x) + noise_sigma *
  N(0, 1)`` (spec 5.6: theta 0.15, sigma 0.3, mu 0), one process per agent and action value,
  restarted at 0 where an episode starts (REF advanced one process for every agent in turn,
  correlating their noises; here they are independent); or Gaussian ``N(0, noise_sigma^2)``.
  The noisy action is clipped to the box and stored as played.  The noise comes from torch's
  generator (in the runner's checkpoint) and the OU state travels with the source's actor carry,
  so a resume continues it.  ``actor("deterministic")`` plays ``mu(o)``
  (``--eval-deterministic``).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from madrl_fast.actors import TorchActor
from madrl_fast.algos.base import EnvSpec, LearnerConfig
from madrl_fast.algos.offpolicy import (
    OFF_POLICY_METRICS,
    NetPolicy,
    OffPolicyConfig,
    OffPolicyLearner,
    polyak_update,
)
from madrl_fast.nets import mlp
from madrl_fast.replay import ReplaySample

OUTPUT_INIT = 3e-3  # the output layers start uniform in +-this (DDPG paper)


@dataclass
class DDPGConfig(OffPolicyConfig):
    """PS-DDPG settings (defaults: REF's DDPG runner as spec 5.6 gives it, paper sizes)."""

    reward_scale: float = 0.01
    """Rewards are multiplied by this in the TD target (REF's DDPG: 0.01)."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor (paper: 1e-4)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic (paper: 1e-3)."""
    tau: float = 0.001
    """Soft target update per gradient step, for the actor and critic targets (REF: 0.001)."""
    noise: Literal["ou", "gaussian"] = "ou"
    """Exploration noise: Ornstein-Uhlenbeck per agent (REF) or independent Gaussian."""
    noise_sigma: float = 0.3
    """OU sigma, or the Gaussian standard deviation (REF: 0.3)."""
    ou_theta: float = 0.15
    """OU mean reversion per step (REF: 0.15)."""

    def _checks(self) -> dict[str, bool]:
        return {
            "actor_lr": self.actor_lr > 0,
            "critic_lr": self.critic_lr > 0,
            "tau": 0.0 < self.tau <= 1.0,
            "noise": self.noise in ("ou", "gaussian"),
            "noise_sigma": self.noise_sigma >= 0,
            "ou_theta": 0.0 <= self.ou_theta <= 1.0,
        }

    def check(self, spec: EnvSpec) -> None:
        space = spec.action_space
        if not isinstance(space, gym.spaces.Box):
            raise ValueError(
                f"DDPG needs Box (continuous) actions, the task has {space}; use --algo dqn for "
                "discrete actions"
            )
        bounded = np.isfinite(space.low).all() and np.isfinite(space.high).all()
        if len(space.shape) != 1 or not bounded:
            raise ValueError(f"DDPG needs a bounded 1-D action box, the task has {space}")
        super().check(spec)


def _small_output(layer: nn.Linear) -> None:
    nn.init.uniform_(layer.weight, -OUTPUT_INIT, OUTPUT_INIT)
    nn.init.uniform_(layer.bias, -OUTPUT_INIT, OUTPUT_INIT)


class Deterministic:
    """What ``TorchActor`` plays for the actor network: ``mode`` (and ``sample``) is ``mu(o)``,
    the log-probabilities are 0 (no distribution; the noise is the exploring actor's)."""

    def __init__(self, actions: Tensor) -> None:
        self.actions = actions

    @property
    def mode(self) -> Tensor:
        return self.actions

    def sample(self) -> Tensor:
        return self.actions

    def log_prob(self, actions: Tensor) -> Tensor:
        return torch.zeros(actions.shape[:-1], dtype=torch.float32)


class Actor(nn.Module):
    """``obs[..., *obs_shape] -> mu(o)[..., k]`` inside the box (module docstring)."""

    def __init__(self, obs_shape: tuple[int, ...], space: gym.spaces.Box, hidden: tuple[int, ...]):
        super().__init__()
        self.obs_shape = tuple(obs_shape)
        self.net = mlp(math.prod(self.obs_shape), hidden, "relu", space.shape[0])
        _small_output(self.net[-1])
        low = torch.as_tensor(space.low, dtype=torch.float32)
        high = torch.as_tensor(space.high, dtype=torch.float32)
        self.register_buffer("centre", (high + low) / 2, persistent=False)
        self.register_buffer("half_range", (high - low) / 2, persistent=False)

    def forward(self, obs: Tensor) -> Tensor:
        lead = obs.shape[: obs.dim() - len(self.obs_shape)]
        return self.centre + self.half_range * torch.tanh(self.net(obs.reshape(*lead, -1)))


class Critic(nn.Module):
    """``Q(obs[B, *obs_shape], actions[B, k]) -> [B]``; the action joins the features at the
    last hidden layer's input (400-300: after the 400; one hidden layer: at the input)."""

    def __init__(self, obs_shape: tuple[int, ...], act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.obs_shape = tuple(obs_shape)
        in_dim = math.prod(self.obs_shape)
        self.first = mlp(in_dim, hidden[:-1], "relu")  # empty (identity) for one hidden layer
        width = hidden[-2] if len(hidden) > 1 else in_dim
        self.rest = mlp(width + act_dim, hidden[-1:], "relu", 1)
        _small_output(self.rest[-1])

    def forward(self, obs: Tensor, actions: Tensor) -> Tensor:
        features = self.first(obs.reshape(obs.shape[0], -1))
        return self.rest(torch.cat([features, actions], dim=-1)).squeeze(-1)


class ActorPolicy(NetPolicy):
    """The actor as a scheme-style policy for ``TorchActor``: ``obs[E, A, ...] ->
    Deterministic``."""

    def __init__(self, actor: Actor) -> None:
        super().__init__(actor, Deterministic)


class OUNoiseActor(TorchActor):
    """``mu(o)`` plus one Ornstein-Uhlenbeck process per agent and action value (module
    docstring), clipped to the box.  The process state ``(E, A, k)`` starts at 0, is set back to
    0 for the envs ``reset(mask)`` names, and is the actor's carry (``carry_state``: what the
    sample source checkpoints)."""

    def __init__(self, policy: nn.Module, action_space: gym.spaces.Box, theta: float, sigma: float):
        super().__init__(policy, action_space, "deterministic")
        self.theta, self.sigma = float(theta), float(sigma)
        self.noise_state: Tensor | None = None

    def _choose(self, dist: Any) -> Tensor:
        actions = dist.mode
        x = self.noise_state
        if x is None or x.shape != actions.shape:
            x = torch.zeros(actions.shape)
        x = x - self.theta * x + self.sigma * torch.randn(actions.shape, generator=self.generator)
        self.noise_state = x
        return torch.maximum(torch.minimum(actions + x, self._high), self._low)

    def reset(self, mask: np.ndarray | None = None) -> None:
        super().reset(mask)
        if self.noise_state is None:
            return
        if mask is None:
            self.noise_state.zero_()
        else:
            self.noise_state[torch.from_numpy(np.asarray(mask, bool))] = 0.0

    def carry_state(self) -> dict[str, Tensor] | None:
        return None if self.noise_state is None else {"ou_state": self.noise_state.clone()}

    def load_carry_state(self, carry: dict[str, Tensor] | None) -> None:
        self.noise_state = None if carry is None else carry["ou_state"].clone()


class DDPGLearner(OffPolicyLearner):
    """PS-DDPG (``algos.base.Learner``)."""

    config_class: ClassVar[type[LearnerConfig]] = DDPGConfig
    metric_fields: ClassVar[tuple[str, ...]] = (
        "critic_loss",  # mean squared TD error of the iteration's gradient steps (nan before)
        "noise_sigma",  # exploration noise scale of this iteration's batch
        "actor_loss",  # mean -Q(o, mu(o)) of the sampled rows
        "q_mean",  # mean Q(o, a) of the sampled rows
        "target_mean",  # mean TD target of the sampled rows
        *OFF_POLICY_METRICS,
    )
    config: DDPGConfig

    def __init__(self, config: DDPGConfig, spec: EnvSpec, seed: int) -> None:
        super().__init__(config, spec, seed)
        obs_shape, space = spec.observation_space.shape, spec.action_space
        self.actor_net = Actor(obs_shape, space, config.hidden)
        self.critic = Critic(obs_shape, space.shape[0], config.hidden)
        self.actor_target = copy.deepcopy(self.actor_net).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_optimizer = torch.optim.Adam(
            self.actor_net.parameters(), lr=config.actor_lr, fused=True
        )
        self.critic_optimizer = torch.optim.Adam(
            self.critic.parameters(), lr=config.critic_lr, fused=True
        )
        self._policy = ActorPolicy(self.actor_net)
        self._params = {  # parameter lists, built once (nn.Module.parameters() walks modules)
            name: list(getattr(self, name).parameters())
            for name in ("actor_net", "critic", "actor_target", "critic_target")
        }

    @property
    def policy(self) -> nn.Module:
        return self._policy

    def _exploring_actor(self) -> TorchActor:
        config, space = self.config, self.spec.action_space
        if config.noise == "ou":
            return OUNoiseActor(self._policy, space, config.ou_theta, config.noise_sigma)
        return TorchActor(self._policy, space, "noise", noise_std=config.noise_sigma)

    def _exploration_metrics(self) -> dict[str, Any]:
        return {"noise_sigma": self.config.noise_sigma}

    def targets(self, rewards: Tensor, next_obs: Tensor, terminated: Tensor) -> Tensor:
        """``reward_scale * r + gamma * (1 - terminated) * Q_target(o', mu_target(o'))``."""
        config = self.config
        with torch.no_grad():
            next_q = self.critic_target(next_obs, self.actor_target(next_obs))
            not_done = (~terminated).to(next_q.dtype)
            return config.reward_scale * rewards + config.gamma * not_done * next_q

    def _gradient_step(self, sample: ReplaySample) -> dict[str, Tensor]:
        config = self.config
        obs = torch.from_numpy(sample.obs)
        actions = torch.from_numpy(sample.actions)
        y = self.targets(
            torch.from_numpy(sample.rewards),
            torch.from_numpy(sample.next_obs),
            torch.from_numpy(sample.terminated),
        )
        q = self.critic(obs, actions)
        critic_loss = F.mse_loss(q, y)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optimizer.step()

        params = self._params
        for p in params["critic"]:  # the actor's loss differentiates mu only
            p.requires_grad_(False)
        actor_loss = -self.critic(obs, self.actor_net(obs)).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        for p in params["critic"]:
            p.requires_grad_(True)

        polyak_update(params["critic_target"], params["critic"], config.tau)
        polyak_update(params["actor_target"], params["actor_net"], config.tau)
        return {
            "critic_loss": critic_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "q_mean": q.detach().mean(),
            "target_mean": y.mean(),
        }

    def _networks_state(self) -> dict[str, Any]:
        return {
            "actor": self.actor_net.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
        }

    def _load_networks_state(self, state: dict[str, Any]) -> None:
        self.actor_net.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critic_target.load_state_dict(state["critic_target"])
        # Optimizer.load_state_dict keeps the given tensors: copy them, or a state taken from a
        # live learner would share its moment estimates with it.
        self.actor_optimizer.load_state_dict(copy.deepcopy(state["actor_optimizer"]))
        self.critic_optimizer.load_state_dict(copy.deepcopy(state["critic_optimizer"]))
