"""Actors: a torch policy as a numpy batch policy, for collection and evaluation.

A learner hands the runner an actor (``Learner.actor(mode)``); sample sources call
``actor.act(obs) -> (actions, log_probs)`` every step and ``actor.reset(mask)`` where episodes
end; evaluation calls ``actor(obs) -> actions``.  One class covers the four ways a policy is
played:

===================  =========================================================================
``stochastic``       sample the policy's distribution (on-policy collection, REF evaluation)
``deterministic``    its mode (greedy for a categorical head, the mean for a Gaussian one)
``epsilon_greedy``   the mode, replaced by a uniform random action with probability epsilon
                     (PS-DQN's exploration; Discrete actions)
``noise``            the mode plus N(0, noise_std²) per action value, clipped to the action box
                     (PS-DDPG's exploration; Box actions)
===================  =========================================================================

The policy is a scheme policy (``madrl_fast.schemes``): ``obs[E, A, ...]`` -> a distribution with
batch shape ``(E, A)``.  A recurrent one keeps its hidden state and previous action per agent
here; ``reset(mask)`` (every env for ``None``) makes the next step start an episode (zero state,
zero previous action), as the env's same-step autoreset requires.  Discrete actions come back as
int32 (the env's dtype), Box actions as float32, unclipped in the stochastic and deterministic
modes (the env clips, or, as REF, does not).

Speed: ``act`` draws from the distribution's tensors directly (softmax + ``torch.multinomial`` on
the normalised logits, ``torch.normal`` on the Gaussian's mean and scale: the very calls
``Categorical.sample`` / ``Normal.sample`` make, so the draws, their log-probabilities and the
generator's consumption are the same) instead of going through ``sample`` and ``log_prob``;
a shared feed-forward policy hands over those tensors without building the distribution
objects at all (``SharedPolicy.dist_tensors``).
``sampler="inverse_cdf"`` (opt-in; other draws, so other results) replaces ``torch.multinomial``
by one uniform per row against the cumulative probabilities, several times cheaper on these
5-action rows.
"""

from __future__ import annotations

import math
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical, Distribution, Independent, Normal

from madrl_fast import timing

ActorMode = Literal["stochastic", "deterministic", "epsilon_greedy", "noise"]
ACTOR_MODES: tuple[str, ...] = ("stochastic", "deterministic", "epsilon_greedy", "noise")
SAMPLERS: tuple[str, ...] = ("multinomial", "inverse_cdf")
_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))  # the constant of Normal.log_prob


class TorchActor:
    """Numpy batch interface to a torch policy: env-dtype actions and their log-probs.

    ``log_probs`` are the policy's log-probabilities of the actions returned (meaningful for
    ``stochastic``; the other modes report them for the action actually played, unclipped).
    ``generator`` drives the epsilon and noise draws (``None``: torch's global generator).
    ``sampler`` picks how ``stochastic`` draws a Discrete action (module docstring).
    """

    def __init__(
        self,
        policy: nn.Module,
        action_space: gym.Space,
        mode: ActorMode = "stochastic",
        epsilon: float = 0.0,
        noise_std: float = 0.0,
        generator: torch.Generator | None = None,
        *,
        sampler: str = "multinomial",
    ):
        if mode not in ACTOR_MODES:
            raise ValueError(f"mode must be one of {ACTOR_MODES}, got {mode!r}")
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        if mode == "epsilon_greedy" and not self.discrete:
            raise ValueError("mode 'epsilon_greedy' needs a Discrete action space")
        if mode == "noise" and self.discrete:
            raise ValueError("mode 'noise' needs a Box action space")
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon!r}")
        if not noise_std >= 0.0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std!r}")
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        self.sampler = sampler
        self.policy = policy
        self.mode = mode
        self.epsilon = float(epsilon)
        self.noise_std = float(noise_std)
        self.generator = generator
        self.action_space = action_space
        self.dtype = np.int32 if self.discrete else np.float32
        self.action_shape = tuple(action_space.shape)
        if not self.discrete:
            self._low = torch.as_tensor(action_space.low, dtype=torch.float32)
            self._high = torch.as_tensor(action_space.high, dtype=torch.float32)
        self.recurrent = bool(getattr(policy, "recurrent", False))
        # Stochastic play of a policy with a tensor path skips the distribution objects.
        self._tensor_path = mode == "stochastic" and bool(
            getattr(policy, "has_dist_tensors", False)
        )
        # Recurrent carry (set on the first call): state [E, A, H], previous actions, and the
        # envs whose next step starts an episode.
        self.state: torch.Tensor | None = None
        self.prev_action: np.ndarray | None = None
        self.pending_reset: np.ndarray | None = None

    def reset_carry(self, num_envs: int, n_agents: int) -> None:
        """A fresh recurrent carry for num_envs envs: zero state, every env starting."""
        if getattr(self.policy, "any_agent_count", False):  # plays any count (a curriculum)
            self.state = self.policy.initial_state(num_envs, n_agents)
        else:
            self.state = self.policy.initial_state(num_envs)
        dtype = np.int64 if self.discrete else np.float32
        self.prev_action = np.zeros((num_envs, n_agents, *self.action_shape), dtype)
        self.pending_reset = np.ones(num_envs, bool)

    def _choose(self, dist: torch.distributions.Distribution) -> torch.Tensor:
        if self.mode == "stochastic":
            return dist.sample()
        actions = dist.mode
        if self.mode == "epsilon_greedy" and self.epsilon > 0:
            shape = actions.shape
            explore = torch.rand(shape, generator=self.generator) < self.epsilon
            random = torch.randint(0, int(self.action_space.n), shape, generator=self.generator)
            actions = torch.where(explore, random, actions)
        elif self.mode == "noise" and self.noise_std > 0:
            noise = torch.randn(actions.shape, generator=self.generator) * self.noise_std
            actions = torch.maximum(torch.minimum(actions + noise, self._high), self._low)
        return actions

    def _draw(self, dist: Distribution | tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, ...]:
        """(actions, log_probs) of a stochastic draw, from the distribution's tensors (a
        tuple: ``(logits,)`` normalised, or ``(loc, scale)``) or from the distribution."""
        if isinstance(dist, tuple):
            if len(dist) == 1:
                return self._draw_categorical(dist[0])
            return self._draw_normal(*dist, 1)
        if isinstance(dist, Categorical) and dist._param is dist.__dict__.get("logits"):
            return self._draw_categorical(dist.logits)  # normalised by Categorical itself
        if isinstance(dist, Independent) and isinstance(dist.base_dist, Normal):
            normal = dist.base_dist
            return self._draw_normal(normal.loc, normal.scale, dist.reinterpreted_batch_ndims)
        actions = dist.sample()  # any other distribution (a learner's own)
        return actions, dist.log_prob(actions)

    def _draw_categorical(self, logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        probs = torch.softmax(logits, dim=-1)  # what Categorical.probs computes
        flat = probs.reshape(-1, logits.shape[-1])
        if self.sampler == "inverse_cdf":
            cdf = flat.cumsum(dim=-1)
            u = torch.rand((flat.shape[0], 1), dtype=flat.dtype, generator=self.generator)
            actions = (u > cdf[:, :-1]).sum(dim=-1)
        else:  # Categorical.sample's call: one draw per row
            actions = torch.multinomial(flat, 1, True).reshape(-1)
        actions = actions.reshape(logits.shape[:-1])
        return actions, logits.gather(-1, actions.unsqueeze(-1)).squeeze(-1)

    @staticmethod
    def _draw_normal(
        loc: torch.Tensor, scale: torch.Tensor, event_dims: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        actions = torch.normal(loc, scale.expand(loc.shape))  # as Normal.sample
        # Normal.log_prob term by term, summed over the event axes as Independent does.
        var = scale**2
        log_prob = -((actions - loc) ** 2) / (2 * var) - scale.log() - _LOG_SQRT_2PI
        if event_dims:
            log_prob = log_prob.reshape(*log_prob.shape[: log_prob.dim() - event_dims], -1).sum(-1)
        return actions, log_prob

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(actions[E, A, ...], log_probs[E, A] float32) for obs[E, A, *obs_shape]."""
        with torch.no_grad():
            with timing.section("sample/policy_forward"):
                if self.recurrent:
                    if self.state is None:
                        self.reset_carry(obs.shape[0], obs.shape[1])
                    dist, self.state = self.policy.step(
                        torch.as_tensor(obs),
                        torch.from_numpy(self.prev_action),
                        self.state,
                        torch.from_numpy(self.pending_reset),
                    )
                elif self._tensor_path:  # no distribution objects per step
                    dist = self.policy.dist_tensors(torch.as_tensor(obs))
                else:
                    dist = self.policy(torch.as_tensor(obs))
            with timing.section("sample/action_sampling"):
                if self.mode == "stochastic":
                    actions, log_probs = self._draw(dist)
                else:
                    actions = self._choose(dist)
                    log_probs = dist.log_prob(actions)
                if self.recurrent:
                    self.prev_action[:] = actions.numpy()
                    self.pending_reset[:] = False
                out = actions.numpy()
                if out.dtype != self.dtype:
                    out = out.astype(self.dtype)
        return out, log_probs.numpy()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs)[0]

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Recurrent: the envs under ``mask`` (every env for ``None``) start an episode next."""
        if self.pending_reset is None:
            return  # not started yet: the first step starts every episode anyway
        if mask is None:
            self.pending_reset[:] = True
        else:
            self.pending_reset |= np.asarray(mask, bool)

    def carry_state(self) -> dict[str, torch.Tensor] | None:
        """The recurrent carry as tensors (for checkpoints), or None."""
        if self.state is None:
            return None
        return {
            "state": self.state.clone(),
            "prev_action": torch.from_numpy(self.prev_action.copy()),
            "pending_reset": torch.from_numpy(self.pending_reset.copy()),
        }

    def load_carry_state(self, carry: dict[str, torch.Tensor] | None) -> None:
        if carry is None:
            self.state = self.prev_action = self.pending_reset = None
            return
        self.state = carry["state"].clone()
        self.prev_action = carry["prev_action"].numpy().copy()
        self.pending_reset = carry["pending_reset"].numpy().copy()
