"""Policy/value networks and TRPO's flat-parameter helpers (madrl_fast.nets)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from madrl_fast.nets import (
    CategoricalHead,
    CNNPolicy,
    GaussianHead,
    GRUPolicy,
    MLPPolicy,
    flat_grad,
    flat_params,
    make_policy,
    mlp,
    set_flat_params,
)

DISCRETE = gym.spaces.Discrete(5)
BOX = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
BATCHES = [(), (7,), (3, 4), (2, 3, 4)]  # (T, num_envs, n_agents) and fewer


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


# ------------------------------------------------------------------------------------------------
# building blocks


def test_mlp_layers_and_output_dim() -> None:
    net = mlp(6, (10, 8), "relu", out_dim=3)
    linear = [m for m in net if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linear] == [(6, 10), (10, 8), (8, 3)]
    assert sum(isinstance(m, torch.nn.ReLU) for m in net) == 2  # no activation after the output
    assert net(torch.zeros(2, 5, 6)).shape == (2, 5, 3)
    assert mlp(6)(torch.zeros(4, 6)).shape == (4, 25)  # paper torso 100-50-25, tanh
    assert isinstance(mlp(6)[1], torch.nn.Tanh)


def test_categorical_probs_sum_to_one() -> None:
    dist = CategoricalHead(4, 5)(torch.randn(3, 2, 4) * 10)
    assert dist.batch_shape == (3, 2)
    torch.testing.assert_close(dist.probs.sum(-1), torch.ones(3, 2))


def test_gaussian_initial_std_is_one() -> None:
    head = GaussianHead(4, 3)
    dist = head(torch.randn(6, 4))
    assert dist.batch_shape == (6,) and dist.event_shape == (3,)
    torch.testing.assert_close(dist.stddev, torch.ones(6, 3))
    torch.testing.assert_close(head.log_std.detach(), torch.zeros(3))


def test_gaussian_min_std_clamps() -> None:
    head = GaussianHead(4, 2, init_log_std=-30.0, min_std=1e-3)
    std = head(torch.randn(5, 4)).stddev
    torch.testing.assert_close(std, torch.full((5, 2), 1e-3))
    with torch.no_grad():
        head.log_std.fill_(np.log(0.5))  # above the floor: untouched
    torch.testing.assert_close(head(torch.randn(5, 4)).stddev, torch.full((5, 2), 0.5))


# ------------------------------------------------------------------------------------------------
# feed-forward and convolutional policies


@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("space", [DISCRETE, BOX], ids=["discrete", "box"])
def test_mlp_policy_shapes(batch: tuple[int, ...], space: gym.spaces.Space) -> None:
    policy = MLPPolicy(9, space)
    dist = policy(torch.randn(*batch, 9))
    assert dist.batch_shape == batch
    actions, log_prob = policy.act(torch.randn(*batch, 9))
    expected = batch if isinstance(space, gym.spaces.Discrete) else (*batch, 2)
    assert actions.shape == expected and log_prob.shape == batch


@pytest.mark.parametrize("space", [DISCRETE, BOX], ids=["discrete", "box"])
def test_act_log_prob_matches_distribution(space: gym.spaces.Space) -> None:
    policy = MLPPolicy(9, space, hidden=(16,))
    obs = torch.randn(4, 3, 9)
    actions, log_prob = policy.act(obs)
    assert not log_prob.requires_grad  # act runs under no_grad
    torch.testing.assert_close(log_prob, policy(obs).log_prob(actions))
    mode, mode_log_prob = policy.act(obs, deterministic=True)
    dist = policy(obs)
    expected = dist.probs.argmax(-1) if isinstance(space, gym.spaces.Discrete) else dist.mean
    torch.testing.assert_close(mode, expected)
    torch.testing.assert_close(mode_log_prob, dist.log_prob(mode))


def test_policy_accepts_numpy_observations() -> None:
    policy = MLPPolicy(9, DISCRETE)
    obs = np.random.default_rng(0).standard_normal((3, 9)).astype(np.float32)
    torch.testing.assert_close(policy(obs).logits, policy(torch.from_numpy(obs)).logits)


@pytest.mark.parametrize("channels", [3, 4])
def test_cnn_policy_shapes(channels: int) -> None:
    policy = CNNPolicy((7, 7, channels), DISCRETE)
    assert policy.conv_out_shape == (8, 3, 3)
    # VALID 3x3 convolutions: 7 -> 5 -> 3.
    x = torch.randn(1, channels, 7, 7)
    first = policy.conv[0](x)
    assert first.shape == (1, 4, 5, 5)
    assert policy.conv[2](first).shape == (1, 8, 3, 3)
    assert policy.torso[0].in_features == 8 * 3 * 3
    dist = policy(torch.rand(2, 5, 7, 7, channels))
    assert dist.batch_shape == (2, 5) and dist.logits.shape == (2, 5, 5)
    assert policy(torch.rand(7, 7, channels)).batch_shape == ()


def test_cnn_reads_channel_last_images() -> None:
    policy = CNNPolicy((7, 6, 4), BOX, hidden=(12,))  # non-square so H and W cannot be swapped
    obs = torch.rand(3, 7, 6, 4)
    features = policy.conv(obs.permute(0, 3, 1, 2)).reshape(3, -1)  # explicit NCHW reference
    expected = policy.head(policy.torso(features)).mean
    torch.testing.assert_close(policy(obs).mean, expected)


@pytest.mark.parametrize("shape", [(147,), (7, 7, 4), (5, 5, 3), (3, 7, 7)])
def test_cnn_rejects_wrong_observation_shape(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="obs"):
        CNNPolicy((7, 7, 3), DISCRETE)(torch.zeros(shape))


# ------------------------------------------------------------------------------------------------
# recurrent policy


def _gru_inputs(space: gym.spaces.Space, steps: int, batch: int) -> tuple[torch.Tensor, ...]:
    obs = torch.randn(steps, batch, 6)
    if isinstance(space, gym.spaces.Discrete):
        prev = torch.randint(0, space.n, (steps, batch))
    else:
        prev = torch.randn(steps, batch, space.shape[0])
    return obs, prev


@pytest.mark.parametrize("feature_hidden", [(100, 50, 25), ()], ids=["features", "raw"])
@pytest.mark.parametrize("space", [DISCRETE, BOX], ids=["discrete", "box"])
def test_gru_sequence_equals_manual_steps(space: gym.spaces.Space, feature_hidden) -> None:
    policy = GRUPolicy(6, space, feature_hidden=feature_hidden)
    steps, batch = 6, 3
    obs, prev = _gru_inputs(space, steps, batch)
    starts = torch.zeros(steps, batch, dtype=torch.bool)
    starts[0, 0] = starts[3, 1] = starts[4, 2] = True
    h0 = torch.randn(batch, 32)
    actions = _gru_inputs(space, steps, batch)[1]  # any valid actions to score

    seq = policy.sequence(obs, prev, starts, h0)
    assert seq.batch_shape == (steps, batch)

    state, manual = h0, []
    for t in range(steps):
        dist, state = policy.step(obs[t], prev[t], state, starts[t])
        manual.append(dist.log_prob(actions[t]))
    torch.testing.assert_close(seq.log_prob(actions), torch.stack(manual))


@pytest.mark.parametrize("space", [DISCRETE, BOX], ids=["discrete", "box"])
def test_gru_reset_cuts_dependence_on_the_past(space: gym.spaces.Space) -> None:
    policy = GRUPolicy(6, space, feature_hidden=(16,))
    steps, batch, cut = 6, 2, 3
    obs, prev = _gru_inputs(space, steps, batch)
    starts = torch.zeros(steps, batch, dtype=torch.bool)
    starts[cut] = True
    h0 = torch.randn(batch, 32)

    obs2, prev2 = _gru_inputs(space, steps, batch)
    obs2[cut:] = obs[cut:]
    prev2[cut + 1 :] = prev[cut + 1 :]  # prev2[cut] differs: the reset must zero it too
    h0_other = torch.randn(batch, 32)

    def outputs(o, p, h):
        dist = policy.sequence(o, p, starts, h)
        return dist.logits if policy.discrete else dist.mean

    a, b = outputs(obs, prev, h0), outputs(obs2, prev2, h0_other)
    assert not torch.allclose(a[:cut], b[:cut])  # the inputs do matter before the reset
    torch.testing.assert_close(a[cut:], b[cut:], rtol=0, atol=0)


def _reference_unroll(policy: GRUPolicy, obs, prev, starts, h0) -> torch.Tensor:
    """The GRU unrolled with ``nn.GRUCell`` itself, per step, stacked by ``torch.stack``."""
    states, h = [], h0
    for t in range(len(obs)):
        if policy.discrete:
            enc = torch.nn.functional.one_hot(prev[t], policy.action_enc_dim).to(obs.dtype)
        else:
            enc = prev[t]
        enc = torch.where(starts[t, :, None], 0.0, enc)
        x = policy.features(torch.cat([obs[t], enc], dim=-1))
        h = policy.cell(x, torch.where(starts[t, :, None], 0.0, h))
        states.append(h)
    return torch.stack(states)


@pytest.mark.parametrize("space", [DISCRETE, BOX], ids=["discrete", "box"])
def test_gru_sequence_second_derivatives_match_a_plain_unroll(space: gym.spaces.Space) -> None:
    # sequence() batches the input path over time and stacks/unbinds with its own autograd
    # Functions (second backward linear in T); TRPO's Fisher-vector products differentiate it
    # twice, so the gradient and a Hessian-vector product must equal a plain unroll's.
    policy = GRUPolicy(6, space, feature_hidden=(8,)).double()
    steps, batch = 7, 3
    obs, prev = _gru_inputs(space, steps, batch)
    obs = obs.double()
    prev = prev if policy.discrete else prev.double()
    starts = torch.rand(steps, batch) < 0.3
    h0 = torch.randn(batch, 32, dtype=torch.float64)
    actions = policy.sequence(obs, prev, starts, h0).sample()
    params = list(policy.parameters())
    vector = [torch.randn_like(p) for p in params]

    def derivatives(log_prob: torch.Tensor) -> list[torch.Tensor]:
        grads = torch.autograd.grad(log_prob.sum(), params, create_graph=True)
        dot = sum((g * v).sum() for g, v in zip(grads, vector, strict=True))
        return [g.detach() for g in grads] + list(torch.autograd.grad(dot, params))

    got = derivatives(policy.sequence(obs, prev, starts, h0).log_prob(actions))
    want = derivatives(
        policy.head(_reference_unroll(policy, obs, prev, starts, h0)).log_prob(actions)
    )
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, rtol=1e-10, atol=1e-12)
    assert any(w.abs().sum() > 0 for w in want[len(params) :])  # the check is not vacuous


def test_gru_rollout_api() -> None:
    policy = GRUPolicy(6, DISCRETE, feature_hidden=())
    state = policy.initial_state((4, 3))
    assert state.shape == (4, 3, 32) and not state.any()
    obs = torch.randn(4, 3, 6)
    placeholder = torch.full((4, 3), -1)  # invalid index, masked by the reset
    reset = torch.ones(4, 1, dtype=torch.bool)  # per-env mask broadcast over agents
    actions, log_prob, new_state = policy.act(obs, placeholder, state + 5.0, reset)
    assert actions.shape == (4, 3) and log_prob.shape == (4, 3) and new_state.shape == (4, 3, 32)
    # Reference: the GRU cell on [obs, zero action encoding] from a zero state.
    x = torch.cat([obs, torch.zeros(4, 3, 5)], dim=-1).reshape(12, 11)
    fresh = policy.cell(x, torch.zeros(12, 32)).reshape(4, 3, 32)
    torch.testing.assert_close(new_state, fresh.detach())
    _, kept = policy.step(obs, torch.zeros(4, 3, dtype=torch.long), state + 5.0, None)
    assert not torch.allclose(kept, fresh)  # without a reset, state and action count
    with pytest.raises(ValueError, match="state"):
        policy.step(obs, actions, torch.zeros(4, 3, 16))
    with pytest.raises(ValueError, match="prev_action"):
        policy.step(obs, torch.zeros(4, 3, 5), state)


# ------------------------------------------------------------------------------------------------
# policy factory


def test_make_policy_kinds() -> None:
    vector = gym.spaces.Box(0.0, 1.0, (148,), np.float32)
    image = gym.spaces.Box(0.0, 1.0, (7, 7, 3), np.float32)
    assert isinstance(make_policy("mlp", vector, DISCRETE), MLPPolicy)
    gru = make_policy("gru", vector, BOX, feature_hidden=())
    assert isinstance(gru, GRUPolicy) and gru.cell.input_size == 150
    cnn = make_policy("cnn", image, DISCRETE, hidden=(32,))
    assert isinstance(cnn, CNNPolicy) and cnn.obs_shape == (7, 7, 3)


# ------------------------------------------------------------------------------------------------
# flat parameter helpers


def test_flat_params_round_trip() -> None:
    policy = MLPPolicy(9, BOX, hidden=(8, 4))
    flat = flat_params(policy)
    assert flat.shape == (sum(p.numel() for p in policy.parameters()),)
    obs = torch.randn(3, 9)
    before = policy(obs).mean.detach()

    new = torch.randn_like(flat)
    set_flat_params(policy, new)
    torch.testing.assert_close(flat_params(policy), new)
    assert not torch.allclose(policy(obs).mean, before)
    offset = 0
    for p in policy.parameters():  # flat layout follows module.parameters() order
        torch.testing.assert_close(p.detach(), new[offset : offset + p.numel()].view_as(p))
        offset += p.numel()

    set_flat_params(policy, flat)
    torch.testing.assert_close(policy(obs).mean.detach(), before)
    snapshot = flat_params(policy)
    snapshot += 1.0  # a copy: editing it leaves the module alone
    torch.testing.assert_close(flat_params(policy), flat)
    with pytest.raises(ValueError, match="flat"):
        set_flat_params(policy, flat[:-1])


def test_flat_grad_matches_backward() -> None:
    policy = MLPPolicy(9, BOX, hidden=(8,))
    obs, actions = torch.randn(5, 9), torch.randn(5, 2)
    loss = -policy(obs).log_prob(actions).mean()
    grad = flat_grad(loss, policy, retain_graph=True)
    loss.backward()
    expected = torch.cat([p.grad.reshape(-1) for p in policy.parameters()])
    torch.testing.assert_close(grad, expected)

    # Parameters the output does not depend on get zeros, not an error.
    mean_only = policy(obs).mean.sum()
    grad = flat_grad(mean_only, [policy.head.log_std, policy.head.mean.bias])
    torch.testing.assert_close(grad, torch.tensor([0.0, 0.0, 5.0, 5.0]))  # d/d bias = batch 5


def test_flat_grad_create_graph_gives_hessian_vector_products() -> None:
    a = torch.tensor([[2.0, 1.0], [1.0, 3.0]])
    w = torch.nn.Parameter(torch.tensor([0.5, -1.0]))
    f = 0.5 * w @ a @ w  # Hessian = a
    g = flat_grad(f, [w], create_graph=True)
    torch.testing.assert_close(g, (a @ w).detach())
    v = torch.tensor([1.0, -2.0])
    hv = flat_grad(g @ v, [w])
    torch.testing.assert_close(hv, a @ v)
    with pytest.raises(ValueError, match="scalar"):
        flat_grad(w * 2, [w])


# ------------------------------------------------------------------------------------------------
# argument validation

BAD_ARGUMENTS = {
    "mlp in_dim 0": lambda: mlp(0),
    "mlp hidden 0": lambda: mlp(4, hidden=(10, 0)),
    "mlp hidden int": lambda: mlp(4, hidden=10),
    "mlp activation": lambda: mlp(4, activation="sigmoid"),
    "mlp out_dim": lambda: mlp(4, out_dim=-1),
    "categorical n": lambda: CategoricalHead(4, 0),
    "gaussian min_std": lambda: GaussianHead(4, 2, min_std=0.0),
    "gaussian act_dim": lambda: GaussianHead(4, True),
    "mlp policy obs_dim": lambda: MLPPolicy(0, DISCRETE),
    "multidiscrete": lambda: MLPPolicy(4, gym.spaces.MultiDiscrete([2, 3])),
    "box 2-d": lambda: MLPPolicy(4, gym.spaces.Box(-1, 1, (2, 2))),
    "discrete start": lambda: MLPPolicy(4, gym.spaces.Discrete(3, start=1)),
    "cnn too small": lambda: CNNPolicy((3, 3, 3), DISCRETE),
    "cnn not image": lambda: CNNPolicy((7, 7), DISCRETE),
    "gru hidden_size": lambda: GRUPolicy(4, DISCRETE, hidden_size=0),
    "gru feature_hidden": lambda: GRUPolicy(4, DISCRETE, feature_hidden=(0,)),
    "unknown kind": lambda: make_policy("lstm", gym.spaces.Box(0, 1, (4,)), DISCRETE),
    "mlp on image": lambda: make_policy("mlp", gym.spaces.Box(0, 1, (7, 7, 3)), DISCRETE),
    "cnn on vector": lambda: make_policy("cnn", gym.spaces.Box(0, 1, (148,)), DISCRETE),
    "discrete obs": lambda: make_policy("mlp", gym.spaces.Discrete(4), DISCRETE),
    "mlp obs dim": lambda: MLPPolicy(4, DISCRETE)(torch.zeros(2, 5)),
}


@pytest.mark.parametrize("build", BAD_ARGUMENTS.values(), ids=BAD_ARGUMENTS.keys())
def test_bad_arguments_raise(build) -> None:
    with pytest.raises(ValueError):
        build()
