"""Multi-agent training schemes (spec 5.2): how n agents map onto policies and TRPO batches.

Every scheme's policy is one ``nn.Module`` with the same interface, so the trainer, the
evaluation and the checkpoints never ask which scheme they hold:

* ``policy(obs)`` with ``obs[*B, A, *obs_shape]`` returns a distribution over each agent's action
  with batch shape ``(*B, A)``; recurrent policies (``policy.recurrent``) take a sequence
  ``obs[T, *B, A, ...]`` plus ``prev_actions[T, *B, A, ...]``, ``starts[T, *B, A]`` (an episode
  starts at this step: zero state and previous action) and ``initial_state[*B, A, H]``;
* ``policy.step(obs[E, A, ...], prev_action, state, reset[E])`` -> ``(dist, new_state)``, one
  rollout step (``state`` is ``None`` for feed-forward policies);
* ``policy.initial_state(E)`` -> zeros ``[E, A, H]``, or ``None``.

==================  =========================================================================
``shared``          one network for every agent; agents are extra batch rows (PS, the paper's)
``concurrent``      one network per agent, held as one module whose parameters carry a leading
                    agent axis and evaluated with ``torch.func.vmap`` (no loop over agents);
                    TRPO updates each agent's weights by its own trust region
                    (``grouped_trpo_step``)
``centralized``     one network on the joint observation (all agents' observations
                    concatenated; images along channels) with factored per-agent heads: a
                    product of per-agent categoricals / one diagonal Gaussian over all agents'
                    actions (the paper's factorisation); it learns from the team-mean reward;
                    its GRU keeps one state per env and sees every agent's previous action
==================  =========================================================================

``SCHEME_INFO`` says how each scheme counts its batch (REF: agent-steps for PS, env-steps else).
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import torch
from torch import Tensor, nn
from torch.distributions import Categorical, Distribution, Independent, Normal

from madrl_fast.nets import GRUPolicy, make_policy

SCHEMES = ("shared", "concurrent", "centralized")
# batch accounting of each scheme (spec 5.2): "agent" = T * E * A rows, "env" = T * E env-steps
SCHEME_INFO = {"shared": "agent", "concurrent": "env", "centralized": "env"}


# ------------------------------------------------------------------------------------------------
# distributions <-> plain tensors (vmap and reshapes work on tensors, not Distribution objects)


def dist_tensors(dist: Distribution) -> tuple[Tensor, ...]:
    """``Categorical`` -> ``(logits,)``; diagonal Gaussian -> ``(loc, scale)``."""
    if isinstance(dist, Categorical):
        return (dist.logits,)
    if isinstance(dist, Independent) and isinstance(dist.base_dist, Normal):
        return dist.base_dist.loc, dist.base_dist.scale
    raise TypeError(f"unsupported distribution {type(dist).__name__}")


def dist_from_tensors(tensors: tuple[Tensor, ...]) -> Distribution:
    """Inverse of ``dist_tensors``; each tensor's last axis is the event (or logits) axis."""
    if len(tensors) == 1:
        return Categorical(logits=tensors[0])
    loc, scale = tensors
    return Independent(Normal(loc, scale), 1)


@contextlib.contextmanager
def _no_arg_validation() -> Iterator[None]:
    """Distribution argument checks branch on tensor values, which vmap cannot batch; the
    distributions built inside vmap are only unpacked again (and rebuilt, checked, outside)."""
    previous = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(False)
    try:
        yield
    finally:
        torch.distributions.Distribution.set_default_validate_args(previous)


# ------------------------------------------------------------------------------------------------
# the scheme policies


class SchemePolicy(nn.Module):
    """Shared plumbing: agent count, recurrence, the rollout step built on ``forward``."""

    any_agent_count = False
    """True when the parameters do not depend on the agent count (parameter sharing): the
    policy then plays any number of agents (the curriculum's lessons), ``n_agents`` being only
    the count it was built for."""

    def __init__(self, n_agents: int, recurrent: bool, hidden_size: int | None):
        super().__init__()
        self.n_agents = n_agents
        self.recurrent = recurrent
        self.hidden_size = hidden_size

    def initial_state(self, num_envs: int, n_agents: int | None = None) -> Tensor | None:
        """Zero recurrent state ``[num_envs, n_agents, H]`` (``n_agents`` None: the built-for
        count), None for a feed-forward policy."""
        if not self.recurrent:
            return None
        ref = next(self.parameters())
        agents = self.n_agents if n_agents is None else n_agents
        return torch.zeros(num_envs, agents, self.hidden_size, dtype=ref.dtype)

    def step(
        self, obs: Any, prev_action: Any, state: Tensor | None, reset: Any
    ) -> tuple[Distribution, Tensor | None]:
        """One rollout step on ``obs[E, A, ...]``: a length-1 sequence for recurrent policies."""
        if not self.recurrent:
            return self(obs), None
        obs = torch.as_tensor(obs)
        starts = torch.as_tensor(reset, dtype=torch.bool)[:, None].expand(obs.shape[:2])
        dist, h = self(
            obs[None], torch.as_tensor(prev_action)[None], starts[None], state, return_state=True
        )
        return dist_from_tensors(tuple(t[0] for t in dist_tensors(dist))), h

    def _check_agents(self, obs: Tensor, event_dims: int) -> None:
        if obs.dim() >= event_dims + 1 and self.any_agent_count:
            return
        if obs.dim() < event_dims + 1 or obs.shape[obs.dim() - event_dims - 1] != self.n_agents:
            raise ValueError(
                f"obs must have shape (..., {self.n_agents} agents, *obs_shape) with "
                f"{event_dims} observation axes, got {tuple(obs.shape)}"
            )


class SharedPolicy(SchemePolicy):
    """Parameter sharing: the single-agent ``base`` policy applied to every agent's rows."""

    any_agent_count = True

    def __init__(self, base: nn.Module, n_agents: int, obs_shape: tuple[int, ...]):
        recurrent = hasattr(base, "sequence")
        super().__init__(n_agents, recurrent, getattr(base, "hidden_size", None))
        self.base = base
        self.obs_shape = tuple(obs_shape)

    def forward(
        self,
        obs: Any,
        prev_actions: Any = None,
        starts: Any = None,
        initial_state: Tensor | None = None,
        return_state: bool = False,
    ) -> Any:
        obs = torch.as_tensor(obs)
        self._check_agents(obs, len(self.obs_shape))
        if not self.recurrent:
            return self.base(obs)
        return self.base.sequence(obs, prev_actions, starts, initial_state, return_state)

    @property
    def has_dist_tensors(self) -> bool:
        """Whether ``dist_tensors`` exists: a feed-forward base with a tensor path."""
        return not self.recurrent and hasattr(self.base, "dist_tensors")

    def dist_tensors(self, obs: Any) -> tuple[Tensor, ...]:
        """``forward(obs)`` as the distribution's tensors (``schemes.dist_tensors`` of it, the
        same values), without building the objects: the actors' per-step path."""
        obs = torch.as_tensor(obs)
        self._check_agents(obs, len(self.obs_shape))
        return self.base.dist_tensors(obs)


class ConcurrentPolicy(SchemePolicy):
    """One policy per agent: ``n_agents`` copies of one architecture, independently initialised,
    whose parameters are stacked along a leading agent axis and run in one ``vmap`` call."""

    def __init__(self, bases: list[nn.Module], obs_shape: tuple[int, ...]):
        recurrent = hasattr(bases[0], "sequence")
        super().__init__(len(bases), recurrent, getattr(bases[0], "hidden_size", None))
        self.obs_shape = tuple(obs_shape)
        stacked, _ = torch.func.stack_module_state(bases)
        # Parameter names may not contain dots; "torso.0.weight" is stored as "torso__0__weight".
        self.stacked = nn.ParameterDict(
            {
                name.replace(".", "__"): nn.Parameter(p.detach().clone())
                for name, p in stacked.items()
            }
        )
        # The template supplies the architecture only; kept out of the registered modules so
        # that its own (unused) parameters are not trained or saved.
        self._template = [copy.deepcopy(bases[0])]

    def _per_agent_params(self) -> dict[str, Tensor]:
        return {name.replace("__", "."): p for name, p in self.stacked.items()}

    def forward(
        self,
        obs: Any,
        prev_actions: Any = None,
        starts: Any = None,
        initial_state: Tensor | None = None,
        return_state: bool = False,
    ) -> Any:
        obs = torch.as_tensor(obs)
        event_dims = len(self.obs_shape)
        self._check_agents(obs, event_dims)
        agent_axis = obs.dim() - event_dims - 1
        template = self._template[0]

        if not self.recurrent:

            def one_agent(params: dict[str, Tensor], obs_j: Tensor) -> tuple[Tensor, ...]:
                with _no_arg_validation():
                    return dist_tensors(torch.func.functional_call(template, params, (obs_j,)))

            outputs = torch.func.vmap(one_agent, in_dims=(0, agent_axis), out_dims=-2)(
                self._per_agent_params(), obs
            )
            return dist_from_tensors(outputs)

        prev_actions = torch.as_tensor(prev_actions)
        starts = torch.as_tensor(starts, dtype=torch.bool)
        # the agent axis of prev_actions: after (T, *B); Box actions have a trailing event axis
        prev_axis = agent_axis

        def one_agent_sequence(
            params: dict[str, Tensor], obs_j: Tensor, prev_j: Tensor, starts_j: Tensor, h0: Tensor
        ) -> tuple[Tensor, ...]:
            with _no_arg_validation():
                dist, h = torch.func.functional_call(
                    template, params, (obs_j, prev_j, starts_j, h0), {"return_state": True}
                )
            return (*dist_tensors(dist), h)

        *outputs, h = torch.func.vmap(
            one_agent_sequence,
            in_dims=(0, agent_axis, prev_axis, agent_axis, initial_state.dim() - 2),
            out_dims=-2,
        )(self._per_agent_params(), obs, prev_actions, starts, initial_state)
        dist = dist_from_tensors(tuple(outputs))
        return (dist, h) if return_state else dist


def joint_observation(obs: Tensor, obs_shape: tuple[int, ...]) -> Tensor:
    """``obs[*B, A, *obs_shape]`` -> one joint observation per env: vectors are concatenated
    (``[*B, A * d]``), channel-last images stacked along channels (``[*B, H, W, A * C]``)."""
    batch = obs.shape[: obs.dim() - len(obs_shape) - 1]
    if len(obs_shape) == 3:  # (A, H, W, C) -> (H, W, A, C) -> (H, W, A * C)
        moved = obs.movedim(len(batch), -2)
        return moved.reshape(*batch, *obs_shape[:2], -1)
    return obs.reshape(*batch, -1)


def joint_observation_space(space: gym.spaces.Box, n_agents: int) -> gym.spaces.Box:
    """The Box of ``joint_observation``."""
    shape = tuple(space.shape)
    low = torch.as_tensor(space.low[None].repeat(n_agents, 0))
    high = torch.as_tensor(space.high[None].repeat(n_agents, 0))
    low, high = joint_observation(low, shape).numpy(), joint_observation(high, shape).numpy()
    return gym.spaces.Box(low, high, dtype=space.dtype)


def wide_action_space(
    action_space: gym.spaces.Discrete | gym.spaces.Box, n_agents: int
) -> gym.spaces.Discrete | gym.spaces.Box:
    """The output space of a centralized network: ``Discrete(n_agents * n)`` (the logits of
    every agent's categorical side by side) or the ``Box`` of the concatenated action vector."""
    if isinstance(action_space, gym.spaces.Discrete):
        return gym.spaces.Discrete(n_agents * int(action_space.n))
    low, high = action_space.low.repeat(n_agents), action_space.high.repeat(n_agents)
    return gym.spaces.Box(low, high, dtype=action_space.dtype)


class JointActionGRU(GRUPolicy):
    """The centralized scheme's recurrent network: a ``GRUPolicy`` on the joint observation
    whose head is the wide action space and whose input action is the joint previous action.

    For a Box task that is the concatenated vector (the parent's encoding of the wide Box); for
    a Discrete one, every agent's previous index as its own one-hot, side by side
    (``index_groups``: one index per agent, not one index of ``Discrete(A * n)``).
    """

    def __init__(
        self,
        obs_dim: int,
        action_space: gym.spaces.Discrete | gym.spaces.Box,
        n_agents: int,
        **kw: Any,
    ):
        super().__init__(obs_dim, wide_action_space(action_space, n_agents), **kw)
        self.index_groups = n_agents


class CentralizedPolicy(SchemePolicy):
    """One network on the joint observation with factored per-agent heads.

    ``base`` is built for the joint observation and a "wide" action space (``Discrete(A * n)``
    or ``Box(A * k)``) whose outputs are reshaped into A per-agent heads: A categoricals over n
    actions, or one diagonal Gaussian over the A * k joint action vector split per agent.  The
    joint policy is the product of the per-agent distributions (``Independent`` over the agent
    axis), which the trainer uses for the surrogate and the KL.

    A recurrent ``base`` (``JointActionGRU``) keeps one hidden state per env: it is held on
    every agent's row of the scheme interface's ``[*B, A, H]`` state (all rows equal), so the
    actors and the trainer carry it as they carry the other schemes' states; an env's episode
    starts for all its agents at once.
    """

    def __init__(self, base: nn.Module, n_agents: int, obs_shape: tuple[int, ...]):
        recurrent = hasattr(base, "sequence")
        super().__init__(n_agents, recurrent, getattr(base, "hidden_size", None))
        self.base = base
        self.obs_shape = tuple(obs_shape)

    def _factored(self, dist: Distribution) -> Distribution:
        tensors = dist_tensors(dist)  # each [*B, A * n] or [*B, A * k]
        return dist_from_tensors(tuple(t.unflatten(-1, (self.n_agents, -1)) for t in tensors))

    def forward(
        self,
        obs: Any,
        prev_actions: Any = None,
        starts: Any = None,
        initial_state: Tensor | None = None,
        return_state: bool = False,
    ) -> Any:
        obs = torch.as_tensor(obs)
        self._check_agents(obs, len(self.obs_shape))
        joint = joint_observation(obs, self.obs_shape)
        if not self.recurrent:
            return self._factored(self.base(joint))
        prev = torch.as_tensor(prev_actions)
        if not self.base.discrete:  # [T, *B, A, k] -> the joint vector [T, *B, A * k]
            prev = prev.flatten(-2)
        env_starts = torch.as_tensor(starts, dtype=torch.bool)[..., 0]  # [T, *B]
        dist, h = self.base.sequence(
            joint, prev, env_starts, initial_state[..., 0, :], return_state=True
        )
        h = h.unsqueeze(-2).expand(*h.shape[:-1], self.n_agents, h.shape[-1])
        dist = self._factored(dist)
        return (dist, h) if return_state else dist


def build_scheme_policy(
    scheme: str,
    kind: str,
    observation_space: gym.spaces.Box,
    action_space: gym.spaces.Discrete | gym.spaces.Box,
    n_agents: int,
    hidden: tuple[int, ...] = (100, 50, 25),
) -> SchemePolicy:
    """The ``scheme``'s policy with ``kind`` ("mlp", "cnn", "gru") networks (torch's global RNG
    initialises them; seed it first)."""
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    if isinstance(n_agents, bool) or not isinstance(n_agents, int) or n_agents < 1:
        raise ValueError(f"n_agents must be a positive integer, got {n_agents!r}")
    size = {"feature_hidden": tuple(hidden)} if kind == "gru" else {"hidden": tuple(hidden)}
    obs_shape = tuple(observation_space.shape)
    if scheme == "shared":
        base = make_policy(kind, observation_space, action_space, **size)
        return SharedPolicy(base, n_agents, obs_shape)
    if scheme == "concurrent":
        bases = [
            make_policy(kind, observation_space, action_space, **size) for _ in range(n_agents)
        ]
        return ConcurrentPolicy(bases, obs_shape)
    joint_space = joint_observation_space(observation_space, n_agents)
    if kind == "gru":
        if len(joint_space.shape) != 1:
            raise ValueError(
                f"'gru' policies need vector observations (obs_dim,), got shape "
                f"{tuple(observation_space.shape)}; use kind='cnn' or a vector observation layout"
            )
        network: nn.Module = JointActionGRU(joint_space.shape[0], action_space, n_agents, **size)
    else:
        network = make_policy(kind, joint_space, wide_action_space(action_space, n_agents), **size)
    return CentralizedPolicy(network, n_agents, obs_shape)


def rollout_steps(scheme: str, batch_size: int, num_envs: int, n_agents: int) -> int:
    """Steps ``T`` of each env per iteration: the batch counts agent-steps for ``shared``,
    env-steps for ``concurrent`` and ``centralized`` (REF's accounting, spec 5.2)."""
    per_step = num_envs * n_agents if SCHEME_INFO[scheme] == "agent" else num_envs
    return math.ceil(batch_size / per_step)


# ------------------------------------------------------------------------------------------------
# the learner's view of a rollout


class JointView:
    """A centralized learner's view of a ``RolloutBuffer``: one row per env-step.

    It has the buffer attributes ``rollout.bootstrap_values`` and ``rollout.gae`` read, with a
    single "agent" whose observation is the joint one and whose reward is the team mean (equal
    to every agent's reward when the rewards are shared; spec 5.2: REF takes agent 0's).
    """

    def __init__(self, buffer: Any):
        shape = buffer.obs_shape
        self.n_agents = 1
        self.terminated, self.truncated = buffer.terminated, buffer.truncated
        self.dones = buffer.dones
        self.obs = _joint_numpy(buffer.obs, shape)[:, :, None]  # (T, E, 1, *joint_shape)
        self.final_obs = _joint_numpy(buffer.final_obs, shape)[:, :, None]
        self.last_obs = _joint_numpy(buffer.last_obs, shape)[:, None]  # (E, 1, *joint_shape)
        self.obs_shape = self.obs.shape[3:]
        self.rewards = buffer.rewards.mean(axis=2, keepdims=True)  # (T, E, 1)


def _joint_numpy(obs: Any, obs_shape: tuple[int, ...]) -> Any:
    return joint_observation(torch.from_numpy(obs), obs_shape).numpy()


def learner_view(scheme: str, buffer: Any) -> Any:
    """What the baseline and GAE see: the buffer itself (one row per agent-step) or, for
    ``centralized``, its ``JointView``."""
    return JointView(buffer) if scheme == "centralized" else buffer
