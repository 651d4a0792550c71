"""Policy networks for the on-policy learners (spec section 5.3), pure PyTorch.

Every network takes observations with any number of leading batch dimensions, e.g.
``(T, num_envs, n_agents, obs_dim)``: parameter sharing makes agents just more batch rows.
Policies return ``torch.distributions`` objects whose batch shape is the observations' leading
shape, so TRPO can call ``log_prob``, ``entropy`` and ``kl_divergence`` on them directly.

=================  ============================================================================
``MLPPolicy``      tanh MLP torso (paper: 100-50-25) + categorical or diagonal-Gaussian head
``CNNPolicy``      two VALID 3x3 convs (4, 8 channels, ReLU) on channel-last images + ReLU MLP
``GRUPolicy``      [obs, previous action] -> optional tanh MLP -> GRU cell (32) -> linear head
``make_policy``    builds one of the above from Gymnasium spaces
``flat_params``    parameter vector helpers for TRPO (``set_flat_params``, ``flat_grad``)
=================  ============================================================================

Action conventions: ``Discrete(n)`` actions are int64 indices of shape ``batch``; ``Box((k,))``
actions are float vectors of shape ``(*batch, k)``, sampled unbounded (the env clips).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import torch
from torch import Tensor, nn
from torch.distributions import Categorical, Distribution, Independent, Normal

__all__ = [
    "CNNPolicy",
    "CategoricalHead",
    "GRUPolicy",
    "GaussianHead",
    "MLPPolicy",
    "flat_grad",
    "flat_params",
    "make_policy",
    "mlp",
    "set_flat_params",
]

ActionSpace = gym.spaces.Discrete | gym.spaces.Box

_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}

# Policy output layers start near zero so the initial policy is near uniform (Discrete) or has
# mean ~0 (Box): exploration is then set by the head alone, not by a random torso.
_HEAD_INIT_GAIN = 0.01


# ------------------------------------------------------------------------------------------------
# argument checks


def _positive_int(name: str, value: Any) -> int:
    """Returns ``value`` as an int, or raises ValueError naming ``name`` if it is not >= 1."""
    if isinstance(value, bool):  # bool is an int subclass; True as a size is always a mistake
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    try:
        as_int = operator.index(value)  # accepts numpy integers (gymnasium's Discrete.n)
    except TypeError:
        raise ValueError(f"{name} must be a positive integer, got {value!r}") from None
    if as_int < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return as_int


def _sizes(name: str, values: Iterable[Any]) -> tuple[int, ...]:
    """Validates a sequence of layer widths (an empty sequence is allowed)."""
    if isinstance(values, int | str):
        raise ValueError(f"{name} must be a sequence of positive integers, got {values!r}")
    return tuple(_positive_int(f"{name}[{i}]", v) for i, v in enumerate(values))


def _check_action_space(action_space: Any) -> ActionSpace:
    """Accepts ``Discrete(n)`` starting at 0 or a one-dimensional ``Box``."""
    if isinstance(action_space, gym.spaces.Discrete):
        if int(action_space.start) != 0:
            raise ValueError(f"Discrete action spaces must start at 0, got {action_space}")
        return action_space
    if isinstance(action_space, gym.spaces.Box):
        if len(action_space.shape) != 1 or action_space.shape[0] < 1:
            raise ValueError(f"Box action spaces must have shape (act_dim,), got {action_space}")
        return action_space
    raise ValueError(
        f"unsupported action space {action_space!r}; expected gymnasium Discrete or 1-D Box"
    )


def _check_trailing(name: str, x: Tensor, shape: tuple[int, ...]) -> None:
    """Raises ValueError unless ``x.shape`` ends with ``shape``."""
    if x.dim() < len(shape) or tuple(x.shape[x.dim() - len(shape) :]) != shape:
        raise ValueError(
            f"{name} must have shape (..., {', '.join(map(str, shape))}), got {tuple(x.shape)}"
        )


# ------------------------------------------------------------------------------------------------
# building blocks


def _init_linear(layer: nn.Linear, gain: float = 1.0) -> nn.Linear:
    """Glorot-uniform weights and zero bias (the initialisation rllab's policies used)."""
    nn.init.xavier_uniform_(layer.weight, gain=gain)
    nn.init.zeros_(layer.bias)
    return layer


def mlp(
    in_dim: int,
    hidden: Sequence[int] = (100, 50, 25),
    activation: str = "tanh",
    out_dim: int | None = None,
) -> nn.Sequential:
    """Fully connected torso ``in -> hidden... (activation)``, plus a linear ``out_dim`` layer."""
    in_dim = _positive_int("in_dim", in_dim)
    hidden = _sizes("hidden", hidden)
    if activation not in _ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
    layers: list[nn.Module] = []
    width = in_dim
    for size in hidden:
        layers += [_init_linear(nn.Linear(width, size)), _ACTIVATIONS[activation]()]
        width = size
    if out_dim is not None:
        layers.append(_init_linear(nn.Linear(width, _positive_int("out_dim", out_dim))))
    return nn.Sequential(*layers)


def _mlp_out_dim(in_dim: int, hidden: Sequence[int]) -> int:
    """Width of ``mlp(in_dim, hidden)``'s output (the input width when there are no layers)."""
    return hidden[-1] if hidden else in_dim


class CategoricalHead(nn.Module):
    """Linear logits over ``n`` actions -> ``Categorical``."""

    def __init__(self, in_dim: int, n: int):
        super().__init__()
        self.n = _positive_int("n", n)
        self.logits = _init_linear(
            nn.Linear(_positive_int("in_dim", in_dim), self.n), _HEAD_INIT_GAIN
        )

    def forward(self, features: Tensor) -> Categorical:
        """Maps features ``[..., in_dim]`` to a distribution with batch shape ``[...]``."""
        return Categorical(logits=self.logits(features))  # logits: [..., n]

    def tensors(self, features: Tensor) -> tuple[Tensor]:
        """``forward``'s distribution as its tensor, without the object: the logits
        normalised exactly as ``Categorical`` normalises them (the actors' per-step path)."""
        logits = self.logits(features)
        return (logits - logits.logsumexp(dim=-1, keepdim=True),)


class GaussianHead(nn.Module):
    """Linear mean, state-independent learned log-std -> diagonal ``Normal`` over ``act_dim``."""

    def __init__(self, in_dim: int, act_dim: int, init_log_std: float = 0.0, min_std: float = 1e-6):
        super().__init__()
        self.act_dim = _positive_int("act_dim", act_dim)
        if not math.isfinite(init_log_std):
            raise ValueError(f"init_log_std must be finite, got {init_log_std!r}")
        if not (math.isfinite(min_std) and min_std > 0.0):
            raise ValueError(f"min_std must be a positive finite number, got {min_std!r}")
        self.min_std = float(min_std)
        self.mean = _init_linear(
            nn.Linear(_positive_int("in_dim", in_dim), self.act_dim), _HEAD_INIT_GAIN
        )
        self.log_std = nn.Parameter(torch.full((self.act_dim,), float(init_log_std)))

    def std(self) -> Tensor:
        """Current standard deviation ``[act_dim]``, clamped below at ``min_std``."""
        # Clamping keeps TRPO's ratio and KL finite if the log-std collapses.
        return self.log_std.exp().clamp_min(self.min_std)

    def forward(self, features: Tensor) -> Independent:
        """Maps features ``[..., in_dim]`` to a distribution with batch shape ``[...]``."""
        mean = self.mean(features)  # [..., act_dim]
        return Independent(Normal(mean, self.std().expand_as(mean)), 1)

    def tensors(self, features: Tensor) -> tuple[Tensor, Tensor]:
        """``forward``'s distribution as ``(loc, scale)``, without the objects."""
        mean = self.mean(features)
        return mean, self.std().expand_as(mean)


def _make_head(
    in_dim: int, action_space: ActionSpace, init_log_std: float, min_std: float
) -> nn.Module:
    """The spec's output layer for ``action_space``: softmax or diagonal Gaussian."""
    if isinstance(action_space, gym.spaces.Discrete):
        return CategoricalHead(in_dim, int(action_space.n))
    return GaussianHead(in_dim, action_space.shape[0], init_log_std, min_std)


def _pick(dist: Distribution, deterministic: bool) -> Tensor:
    """A sample, or the mode (argmax / mean) when ``deterministic``."""
    return dist.mode if deterministic else dist.sample()


class _Policy(nn.Module):
    """Shared plumbing: action-space bookkeeping and observation conversion."""

    def __init__(self, action_space: Any):
        super().__init__()
        self.action_space = _check_action_space(action_space)
        self.discrete = isinstance(self.action_space, gym.spaces.Discrete)

    def _as_obs(self, obs: Tensor | Any, shape: tuple[int, ...]) -> Tensor:
        """Converts array-likes (e.g. env numpy views) to this module's dtype and device."""
        ref = next(self.parameters())
        obs = torch.as_tensor(obs, dtype=ref.dtype, device=ref.device)
        _check_trailing("obs", obs, shape)
        return obs

    @torch.no_grad()
    def act(self, obs: Tensor, deterministic: bool = False) -> tuple[Tensor, Tensor]:
        """Samples (or takes the mode of) actions without grad; returns ``(actions, log_prob)``."""
        dist = self(obs)
        actions = _pick(dist, deterministic)
        return actions, dist.log_prob(actions)


# ------------------------------------------------------------------------------------------------
# policies


class MLPPolicy(_Policy):
    """Feed-forward policy: MLP torso on vector observations, categorical or Gaussian head."""

    def __init__(
        self,
        obs_dim: int,
        action_space: ActionSpace,
        hidden: Sequence[int] = (100, 50, 25),
        activation: str = "tanh",
        init_log_std: float = 0.0,
        min_std: float = 1e-6,
    ):
        super().__init__(action_space)
        self.obs_dim = _positive_int("obs_dim", obs_dim)
        hidden = _sizes("hidden", hidden)
        self.torso = mlp(self.obs_dim, hidden, activation)
        self.head = _make_head(
            _mlp_out_dim(self.obs_dim, hidden), self.action_space, init_log_std, min_std
        )

    def forward(self, obs: Tensor) -> Distribution:
        """Maps ``obs[..., obs_dim]`` to an action distribution with batch shape ``[...]``."""
        return self.head(self.torso(self._as_obs(obs, (self.obs_dim,))))

    def dist_tensors(self, obs: Tensor) -> tuple[Tensor, ...]:
        """``forward`` as the head's tensors (``CategoricalHead.tensors``/``GaussianHead``'s),
        the same values without building distribution objects."""
        return self.head.tensors(self.torso(self._as_obs(obs, (self.obs_dim,))))


class CNNPolicy(_Policy):
    """Convolutional policy for channel-last ``(H, W, C)`` image observations (Pursuit)."""

    def __init__(
        self,
        obs_shape: Sequence[int],
        action_space: ActionSpace,
        hidden: Sequence[int] = (100, 50, 25),
        init_log_std: float = 0.0,
        min_std: float = 1e-6,
    ):
        super().__init__(action_space)
        if isinstance(obs_shape, int | str) or len(obs_shape) != 3:
            raise ValueError(f"obs_shape must be (R, R, C) channel-last, got {obs_shape!r}")
        h, w, c = (_positive_int(f"obs_shape[{i}]", v) for i, v in enumerate(obs_shape))
        if h < 5 or w < 5:
            raise ValueError(
                f"two VALID 3x3 convolutions need an image of at least 5x5, got {h}x{w}"
            )
        self.obs_shape = (h, w, c)
        hidden = _sizes("hidden", hidden)
        # VALID 3x3, stride 1: each conv trims one cell per side, so R -> R - 2 -> R - 4.
        self.conv = nn.Sequential(
            nn.Conv2d(c, 4, kernel_size=3, stride=1, padding=0),
            nn.ReLU(),
            nn.Conv2d(4, 8, kernel_size=3, stride=1, padding=0),
            nn.ReLU(),
        )
        self.conv_out_shape = (8, h - 4, w - 4)
        conv_dim = math.prod(self.conv_out_shape)
        self.torso = mlp(conv_dim, hidden, "relu")
        self.head = _make_head(
            _mlp_out_dim(conv_dim, hidden), self.action_space, init_log_std, min_std
        )

    def forward(self, obs: Tensor) -> Distribution:
        """Maps ``obs[..., H, W, C]`` to an action distribution with batch shape ``[...]``."""
        obs = self._as_obs(obs, self.obs_shape)
        batch = obs.shape[:-3]
        images = obs.reshape(-1, *self.obs_shape).permute(0, 3, 1, 2)  # [N, C, H, W]
        features = self.conv(images).reshape(*batch, -1)  # [..., 8 * (H-4) * (W-4)]
        return self.head(self.torso(features))

    def dist_tensors(self, obs: Tensor) -> tuple[Tensor, ...]:
        """``forward`` as the head's tensors (see ``MLPPolicy.dist_tensors``)."""
        obs = self._as_obs(obs, self.obs_shape)
        batch = obs.shape[:-3]
        images = obs.reshape(-1, *self.obs_shape).permute(0, 3, 1, 2)
        return self.head.tensors(self.torso(self.conv(images).reshape(*batch, -1)))


class _StackSteps(torch.autograd.Function):
    """``torch.stack(steps)`` along a new leading time axis, whose backward is one unbind.

    Autograd's own stack backward takes the T gradients with T ``select`` calls; a second
    backward (TRPO's Fisher-vector products differentiate the gradient again) turns every one
    of them into a zero tensor the size of the whole sequence plus a copy, which is quadratic
    in T: at the concurrent scheme's 1 500-step rollouts it was most of an iteration's time.
    Here each direction is the other's single op, at every order of differentiation.
    """

    generate_vmap_rule = True  # the concurrent scheme calls this inside torch.func.vmap

    @staticmethod
    def forward(*steps: Tensor) -> Tensor:
        return torch.stack(steps)

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple[Tensor, ...], output: Tensor) -> None:
        pass

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, ...]:
        return _UnbindSteps.apply(grad)


class _UnbindSteps(torch.autograd.Function):
    """``sequence.unbind(0)`` whose backward is one stack (see ``_StackSteps``)."""

    generate_vmap_rule = True

    @staticmethod
    def forward(sequence: Tensor) -> tuple[Tensor, ...]:
        return sequence.unbind(0)

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple[Tensor], output: tuple[Tensor, ...]) -> None:
        pass

    @staticmethod
    def backward(ctx: Any, *grads: Tensor) -> Tensor:
        return _StackSteps.apply(*grads)


def _unbind_steps(sequence: Tensor) -> tuple[Tensor, ...]:
    # Without grad (the rollouts' one-step sequences) the plain op: a custom Function under
    # vmap costs more per call than the whole step.
    return _UnbindSteps.apply(sequence) if torch.is_grad_enabled() else sequence.unbind(0)


def _stack_steps(steps: list[Tensor]) -> Tensor:
    return _StackSteps.apply(*steps) if torch.is_grad_enabled() else torch.stack(steps)


def _gru_update(cell: nn.GRUCell, input_gates: Tensor, h: Tensor) -> Tensor:
    """``cell(x, h)`` written out from its weights (the standard GRU update, r/z/n gate order),
    given the input's gate pre-activations ``input_gates = linear(x, weight_ih, bias_ih)``.

    The fused ``gru_cell`` kernel has no vmap batching rule, so the concurrent scheme's
    per-agent weights would fall back to a slow per-agent loop; these few ops batch natively.
    Taking the input gates precomputed lets ``GRUPolicy.sequence`` project every step's input
    in one matmul outside its loop over time, which then holds only the recurrent part.
    """
    gh = nn.functional.linear(h, cell.weight_hh, cell.bias_hh)  # [..., 3 * hidden]
    i_r, i_z, i_n = input_gates.chunk(3, dim=-1)
    h_r, h_z, h_n = gh.chunk(3, dim=-1)
    reset = torch.sigmoid(i_r + h_r)
    update = torch.sigmoid(i_z + h_z)
    new = torch.tanh(i_n + reset * h_n)
    return (1.0 - update) * new + update * h


class GRUPolicy(_Policy):
    """Recurrent policy: [obs, previous action] -> optional tanh MLP -> GRU cell -> linear head.

    ``prev_action`` is the action taken on the step before ``obs``; rows whose ``reset`` flag is
    set (an episode starts there) see a zero state and a zero previous-action encoding instead.
    """

    index_groups = 1
    """Discrete previous actions come as this many indices per row (a joint action of several
    agents: ``Discrete(groups * n)`` read as ``groups`` one-hots of ``n`` side by side)."""

    def __init__(
        self,
        obs_dim: int,
        action_space: ActionSpace,
        hidden_size: int = 32,
        feature_hidden: Sequence[int] = (100, 50, 25),
        init_log_std: float = 0.0,
        min_std: float = 1e-6,
    ):
        super().__init__(action_space)
        self.obs_dim = _positive_int("obs_dim", obs_dim)
        self.hidden_size = _positive_int("hidden_size", hidden_size)
        feature_hidden = _sizes("feature_hidden", feature_hidden)
        # One-hot for Discrete, the raw vector for Box.
        self.action_enc_dim = (
            int(self.action_space.n) if self.discrete else self.action_space.shape[0]
        )
        in_dim = self.obs_dim + self.action_enc_dim
        self.features = mlp(in_dim, feature_hidden, "tanh")  # empty Sequential when ()
        self.cell = nn.GRUCell(_mlp_out_dim(in_dim, feature_hidden), self.hidden_size)
        self.head = _make_head(self.hidden_size, self.action_space, init_log_std, min_std)

    def initial_state(self, batch_shape: int | Sequence[int]) -> Tensor:
        """Zero hidden state ``[*batch_shape, hidden_size]``."""
        batch = (batch_shape,) if isinstance(batch_shape, int) else tuple(batch_shape)
        ref = next(self.parameters())
        return torch.zeros(*batch, self.hidden_size, dtype=ref.dtype, device=ref.device)

    def _encode_action(self, prev_action: Tensor | Any, batch: torch.Size, reset: Tensor) -> Tensor:
        """Previous action as ``[*batch, action_enc_dim]``, zero on reset rows."""
        ref = next(self.parameters())
        if self.discrete:
            groups = self.index_groups
            shape = tuple(batch) if groups == 1 else (*batch, groups)
            idx = torch.as_tensor(prev_action, device=ref.device)
            if idx.shape != shape or idx.is_floating_point():
                per_agent = "" if groups == 1 else " (one per agent of the joint action)"
                raise ValueError(
                    f"prev_action must be integer indices of shape {shape}{per_agent}, "
                    f"got {idx.dtype} {tuple(idx.shape)}"
                )
            # Reset rows may hold a placeholder index; map it to 0 before one_hot sees it.
            idx = torch.where(reset if groups == 1 else reset.unsqueeze(-1), 0, idx.long())
            # A comparison, not one_hot: one_hot checks index values, which vmap cannot batch.
            classes = torch.arange(self.action_enc_dim // groups, device=ref.device)
            enc = (idx.unsqueeze(-1) == classes).to(ref.dtype)
            if groups > 1:  # the groups' one-hots side by side
                enc = enc.flatten(-2)
        else:
            enc = torch.as_tensor(prev_action, dtype=ref.dtype, device=ref.device)
            if enc.shape != (*batch, self.action_enc_dim):
                raise ValueError(
                    f"prev_action must have shape "
                    f"{(*batch, self.action_enc_dim)}, got {tuple(enc.shape)}"
                )
        # where, not multiply: a NaN placeholder on a reset row must not leak through.
        return torch.where(reset.unsqueeze(-1), 0.0, enc)

    def _reset_rows(
        self, reset_mask: Tensor | Any | None, batch: torch.Size, device: torch.device
    ) -> Tensor:
        """``reset_mask`` as a bool tensor of shape ``batch`` (all False when None)."""
        if reset_mask is None:
            return torch.zeros(batch, dtype=torch.bool, device=device)
        reset = torch.as_tensor(reset_mask, dtype=torch.bool, device=device)
        try:  # a per-env mask [num_envs, 1] may broadcast over agents
            return reset.expand(batch)
        except RuntimeError:
            raise ValueError(
                f"reset_mask of shape {tuple(reset.shape)} does not broadcast "
                f"to the batch shape {tuple(batch)}"
            ) from None

    def _input_gates(self, obs: Tensor, prev_action: Tensor | Any, reset: Tensor) -> Tensor:
        """The GRU's input gate pre-activations ``[*batch, 3 * hidden]`` from ``obs[*batch,
        obs_dim]`` and the previous action: the part of a step that does not need the state."""
        x = torch.cat([obs, self._encode_action(prev_action, obs.shape[:-1], reset)], dim=-1)
        return nn.functional.linear(self.features(x), self.cell.weight_ih, self.cell.bias_ih)

    def _check_state(self, state: Tensor, batch: torch.Size) -> None:
        if tuple(state.shape) != (*batch, self.hidden_size):
            raise ValueError(
                f"state must have shape {(*batch, self.hidden_size)}, got {tuple(state.shape)}"
            )

    def _advance(
        self,
        obs: Tensor | Any,
        prev_action: Tensor | Any,
        state: Tensor,
        reset_mask: Tensor | Any | None,
    ) -> Tensor:
        """One GRU update; returns the new hidden state ``[*batch, hidden_size]``."""
        obs = self._as_obs(obs, (self.obs_dim,))
        batch = obs.shape[:-1]
        self._check_state(state, batch)
        reset = self._reset_rows(reset_mask, batch, obs.device)
        state = torch.where(reset.unsqueeze(-1), 0.0, state)
        return _gru_update(self.cell, self._input_gates(obs, prev_action, reset), state)

    def step(
        self, obs: Tensor, prev_action: Tensor, state: Tensor, reset_mask: Tensor | None = None
    ) -> tuple[Distribution, Tensor]:
        """One rollout step on ``obs[*batch, obs_dim]``; returns ``(dist, new_state)``."""
        h = self._advance(obs, prev_action, state, reset_mask)
        return self.head(h), h

    @torch.no_grad()
    def act(
        self,
        obs: Tensor,
        prev_action: Tensor,
        state: Tensor,
        reset_mask: Tensor | None = None,
        deterministic: bool = False,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``step`` without grad, then sample; returns ``(actions, log_prob, new_state)``."""
        dist, h = self.step(obs, prev_action, state, reset_mask)
        actions = _pick(dist, deterministic)
        return actions, dist.log_prob(actions), h

    def forward(
        self,
        obs: Tensor,
        prev_actions: Tensor,
        starts: Tensor,
        initial_state: Tensor,
        return_state: bool = False,
    ) -> Distribution | tuple[Distribution, Tensor]:
        """``sequence``; with ``return_state`` also the hidden state after the last step.

        Being ``forward``, this is what ``torch.func.functional_call`` (used by the concurrent
        scheme's per-agent weights) runs.
        """
        return self.sequence(obs, prev_actions, starts, initial_state, return_state)

    def sequence(
        self,
        obs: Tensor,
        prev_actions: Tensor,
        starts: Tensor,
        initial_state: Tensor,
        return_state: bool = False,
    ) -> Distribution | tuple[Distribution, Tensor]:
        """Unrolls over ``obs[T, *batch, obs_dim]``; returns a distribution over ``[T, *batch]``."""
        # prev_actions: [T, *batch] (Discrete) or [T, *batch, act_dim]; starts: [T, *batch] bool;
        # initial_state: [*batch, hidden] (the state before step 0, ignored where starts[0]).
        obs = self._as_obs(obs, (self.obs_dim,))
        length, batch = len(obs), obs.shape[1:-1]
        if len(prev_actions) != length or len(starts) != length:
            raise ValueError(
                f"obs, prev_actions and starts need the same length T; got "
                f"{length}, {len(prev_actions)}, {len(starts)}"
            )
        self._check_state(initial_state, batch)
        starts = self._reset_rows(starts, obs.shape[:-1], obs.device)
        # Every step's input, features and input gates at once; the loop keeps the recurrence.
        input_gates = self._input_gates(obs, prev_actions, starts)  # [T, *batch, 3 * hidden]
        h = initial_state
        states = []
        # Not input_gates[t] and torch.stack: their (second) backward is quadratic in T.
        steps = zip(_unbind_steps(input_gates), starts.unsqueeze(-1).unbind(0), strict=True)
        for gates_t, start_t in steps:  # the state is zeroed where an episode starts (_advance)
            h = _gru_update(self.cell, gates_t, torch.where(start_t, 0.0, h))
            states.append(h)
        dist = self.head(_stack_steps(states))  # head over [T, *batch, hidden]
        return (dist, h) if return_state else dist


def make_policy(
    kind: str, observation_space: gym.spaces.Space, action_space: ActionSpace, **kw: Any
) -> nn.Module:
    """Builds an ``"mlp"``, ``"gru"`` or ``"cnn"`` policy for the given single-agent spaces."""
    if not isinstance(observation_space, gym.spaces.Box):
        raise ValueError(f"observation_space must be a gymnasium Box, got {observation_space!r}")
    shape = tuple(observation_space.shape)
    if kind in ("mlp", "gru"):
        if len(shape) != 1:
            raise ValueError(
                f"{kind!r} policies need vector observations (obs_dim,), got shape "
                f"{shape}; use kind='cnn' or a vector observation layout"
            )
        cls = MLPPolicy if kind == "mlp" else GRUPolicy
        return cls(shape[0], action_space, **kw)
    if kind == "cnn":
        if len(shape) != 3:
            raise ValueError(f"'cnn' policies need image observations (R, R, C), got shape {shape}")
        return CNNPolicy(shape, action_space, **kw)
    raise ValueError(f"kind must be one of 'mlp', 'gru', 'cnn'; got {kind!r}")


# ------------------------------------------------------------------------------------------------
# flat parameter vectors (TRPO works in the space of all policy parameters at once)


def _param_list(params: nn.Module | Iterable[Tensor]) -> list[Tensor]:
    """The parameters of a module, or the given tensors, as a list in a fixed order."""
    return list(params.parameters()) if isinstance(params, nn.Module) else list(params)


def flat_params(params: nn.Module | Iterable[Tensor]) -> Tensor:
    """All parameters of a module (or the given tensors) as one detached copy ``[num_params]``."""
    return torch.cat([p.detach().reshape(-1) for p in _param_list(params)]).clone()


def set_flat_params(params: nn.Module | Iterable[Tensor], flat: Tensor) -> None:
    """Writes a ``[num_params]`` vector (as made by ``flat_params``) into the parameters of a
    module (or the given tensors), in place."""
    params = _param_list(params)
    total = sum(p.numel() for p in params)
    if flat.dim() != 1 or flat.numel() != total:
        raise ValueError(
            f"flat must be a vector of {total} parameters, got shape {tuple(flat.shape)}"
        )
    offset = 0
    with torch.no_grad():  # an optimiser-free update must not enter the autograd graph
        for p in params:
            p.copy_(flat[offset : offset + p.numel()].view_as(p))
            offset += p.numel()


def flat_grad(
    output: Tensor,
    params: nn.Module | Iterable[Tensor],
    retain_graph: bool = False,
    create_graph: bool = False,
) -> Tensor:
    """Gradient of scalar ``output`` w.r.t. ``params`` as one vector (zeros for unused ones)."""
    if output.numel() != 1:
        raise ValueError(f"output must be a scalar, got shape {tuple(output.shape)}")
    tensors = _param_list(params)
    # create_graph implies keeping the graph: Fisher-vector products differentiate this again.
    grads = torch.autograd.grad(
        output,
        tensors,
        retain_graph=retain_graph or create_graph,
        create_graph=create_graph,
        allow_unused=True,
    )
    return torch.cat(
        [
            (torch.zeros_like(p) if g is None else g).reshape(-1)
            for p, g in zip(tensors, grads, strict=True)
        ]
    )
