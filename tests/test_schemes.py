"""Training schemes: per-agent weights of the concurrent policy, the centralized factored
policy, and every scheme / policy type learning a probe task to its known optimum."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import pytest
import torch

from madrl_fast import registry, train
from madrl_fast.algos.trpo import TRPOConfig
from madrl_fast.nets import make_policy
from madrl_fast.schemes import (
    ConcurrentPolicy,
    build_scheme_policy,
    joint_observation,
    rollout_steps,
)
from tests.probe_env import PROBE_SPEC, TEAM_SPEC
from tests.train_helpers import configs

OBS = gym.spaces.Box(-1.0, 1.0, (5,))
DISCRETE, BOX = gym.spaces.Discrete(4), gym.spaces.Box(-1.0, 1.0, (2,))


@pytest.fixture
def probe(monkeypatch):
    monkeypatch.setitem(registry.TASKS, "probe", PROBE_SPEC)


# ------------------------------------------------------------------------------------------------
# the policies


@pytest.mark.parametrize("action_space", [DISCRETE, BOX])
def test_concurrent_policy_is_each_agents_own_network(action_space):
    torch.manual_seed(0)
    bases = [make_policy("mlp", OBS, action_space, hidden=(8,)) for _ in range(3)]
    policy = ConcurrentPolicy(bases, OBS.shape)
    obs = torch.randn(7, 2, 3, 5)
    dist = policy(obs)
    assert dist.batch_shape == (7, 2, 3)
    for j, base in enumerate(bases):
        expected = base(obs[:, :, j])
        actions = expected.sample()
        got = dist.log_prob(torch.stack([actions] * 3, dim=2))[:, :, j]
        torch.testing.assert_close(got, expected.log_prob(actions))
    # Agent j's gradient reaches only agent j's slice of the stacked weights.
    dist.log_prob(dist.sample())[:, :, 1].sum().backward()
    for p in policy.parameters():
        assert p.grad[0].abs().sum() == 0 and p.grad[2].abs().sum() == 0
        assert p.grad[1].abs().sum() > 0 or p.dim() == 2 and p.shape[1] == 2  # log-std of Box


def test_concurrent_gru_matches_per_agent_sequences():
    torch.manual_seed(1)
    bases = [make_policy("gru", OBS, DISCRETE, feature_hidden=(8,)) for _ in range(2)]
    policy = ConcurrentPolicy(bases, OBS.shape)
    T, E = 6, 3
    obs = torch.randn(T, E, 2, 5)
    prev = torch.randint(0, 4, (T, E, 2))
    starts = torch.rand(T, E, 2) < 0.3
    h0 = torch.randn(E, 2, 32)
    dist, h = policy(obs, prev, starts, h0, return_state=True)
    for j, base in enumerate(bases):
        d_j, h_j = base(obs[:, :, j], prev[:, :, j], starts[:, :, j], h0[:, j], return_state=True)
        torch.testing.assert_close(dist.logits[:, :, j], d_j.logits)
        torch.testing.assert_close(h[:, j], h_j)


def test_concurrent_gru_second_derivatives_match_per_agent_sequences():
    # The stacked weights run under vmap (with the GRU's own stack/unbind autograd Functions):
    # gradient and Hessian-vector product must equal each agent's own network's.
    torch.manual_seed(3)
    bases = [make_policy("gru", OBS, DISCRETE, feature_hidden=(8,)).double() for _ in range(2)]
    policy = ConcurrentPolicy(bases, OBS.shape)
    T, E = 6, 3
    obs = torch.randn(T, E, 2, 5, dtype=torch.float64)
    prev = torch.randint(0, 4, (T, E, 2))
    starts = torch.rand(T, E, 2) < 0.3
    h0 = torch.randn(E, 2, 32, dtype=torch.float64)
    actions = torch.randint(0, 4, (T, E, 2))
    stacked = dict(policy.stacked.items())
    vector = {name: torch.randn_like(p) for name, p in stacked.items()}

    log_prob = policy(obs, prev, starts, h0).log_prob(actions).sum()
    grads = torch.autograd.grad(log_prob, list(stacked.values()), create_graph=True)
    dot = sum((g * vector[name]).sum() for g, name in zip(grads, stacked, strict=True))
    hvp = dict(zip(stacked, torch.autograd.grad(dot, list(stacked.values())), strict=True))
    grads = dict(zip(stacked, grads, strict=True))
    for j, base in enumerate(bases):
        named = {name.replace(".", "__"): p for name, p in base.named_parameters()}
        d_j = base(obs[:, :, j], prev[:, :, j], starts[:, :, j], h0[:, j])
        g_j = torch.autograd.grad(
            d_j.log_prob(actions[:, :, j]).sum(), list(named.values()), create_graph=True
        )
        dot_j = sum((g * vector[name][j]).sum() for g, name in zip(g_j, named, strict=True))
        hvp_j = torch.autograd.grad(dot_j, list(named.values()))
        for name, g, h in zip(named, g_j, hvp_j, strict=True):
            torch.testing.assert_close(grads[name][j], g, rtol=1e-10, atol=1e-12)
            torch.testing.assert_close(hvp[name][j], h, rtol=1e-10, atol=1e-12)
    assert any(h.abs().sum() > 0 for h in hvp.values())


@pytest.mark.parametrize("action_space", [DISCRETE, BOX])
def test_centralized_policy_factors_over_agents(action_space):
    torch.manual_seed(2)
    policy = build_scheme_policy("centralized", "mlp", OBS, action_space, 3, (8,))
    obs = torch.randn(4, 3, 5)
    dist = policy(obs)
    assert dist.batch_shape == (4, 3)
    # Every agent's head sees the joint observation: changing agent 2's obs moves agent 0's.
    other = obs.clone()
    other[:, 2] += 1.0
    a0 = dist.sample()
    assert not torch.allclose(dist.log_prob(a0)[:, 0], policy(other).log_prob(a0)[:, 0])


@pytest.mark.parametrize("action_space", [DISCRETE, BOX])
def test_centralized_gru_keeps_one_state_per_env_and_sees_every_agents_action(action_space):
    torch.manual_seed(3)
    A, T, E = 3, 5, 2
    policy = build_scheme_policy("centralized", "gru", OBS, action_space, A, (8,))
    assert policy.recurrent and policy.initial_state(E).shape == (E, A, policy.hidden_size)
    obs = torch.randn(T, E, A, 5)
    discrete = isinstance(action_space, gym.spaces.Discrete)
    prev = torch.randint(0, 4, (T, E, A)) if discrete else torch.randn(T, E, A, 2)
    starts = (torch.rand(T, E) < 0.3)[:, :, None].expand(T, E, A)
    h0 = torch.randn(E, 1, policy.hidden_size).expand(E, A, -1)
    dist, h = policy(obs, prev, starts, h0, return_state=True)
    assert dist.batch_shape == (T, E, A) and h.shape == (E, A, policy.hidden_size)
    assert torch.equal(h[:, 0], h[:, 2])  # one joint state, on every agent's row
    # Stepping one step at a time (the actors) gives the unrolled sequence (the TRPO step).
    state, step_logps = h0, []
    action = dist.sample()
    for t in range(T):
        d, state = policy.step(obs[t], prev[t], state, starts[t, :, 0])
        step_logps.append(d.log_prob(action[t]))
    torch.testing.assert_close(torch.stack(step_logps), dist.log_prob(action))
    torch.testing.assert_close(state, h)
    # Agent 0's action distribution depends on agent 2's previous action (the joint input).
    other = prev.clone()
    other[1:, :, 2] = (other[1:, :, 2] + 1) % 4 if discrete else other[1:, :, 2] + 1.0
    starts_none = torch.zeros(T, E, A, dtype=torch.bool)
    a = policy(obs, prev, starts_none, h0).log_prob(action)[1:, :, 0]
    b = policy(obs, other, starts_none, h0).log_prob(action)[1:, :, 0]
    assert not torch.allclose(a, b)


def test_joint_observation_layouts():
    vec = torch.arange(2 * 3 * 4.0).reshape(2, 3, 4)  # (E, A, d)
    assert torch.equal(joint_observation(vec, (4,)), vec.reshape(2, 12))
    img = torch.randn(2, 3, 5, 5, 2)  # (E, A, H, W, C)
    joint = joint_observation(img, (5, 5, 2))
    assert joint.shape == (2, 5, 5, 6)
    assert torch.equal(joint[:, :, :, 2:4], img[:, 1])  # agent 1's channels


def test_batch_accounting_per_scheme():
    assert rollout_steps("shared", 24000, 16, 8) == 188  # agent-steps
    assert rollout_steps("concurrent", 24000, 16, 8) == 1500  # env-steps
    assert rollout_steps("centralized", 24000, 16, 8) == 1500


def test_bad_scheme_arguments():
    with pytest.raises(ValueError, match="scheme"):
        build_scheme_policy("pooled", "mlp", OBS, DISCRETE, 2)
    with pytest.raises(ValueError, match="vector observations"):
        build_scheme_policy("centralized", "gru", gym.spaces.Box(0, 1, (3, 3, 2)), DISCRETE, 2)
    with pytest.raises(ValueError, match="n_agents"):
        build_scheme_policy("shared", "mlp", OBS, DISCRETE, 0)
    with pytest.raises(ValueError, match="agents"):
        build_scheme_policy("concurrent", "mlp", OBS, DISCRETE, 3)(torch.randn(4, 2, 5))
    joint_gru = build_scheme_policy("centralized", "gru", OBS, DISCRETE, 2)
    with pytest.raises(ValueError, match="per agent"):  # one previous index for each agent
        joint_gru.step(
            torch.randn(3, 2, 5),
            torch.zeros(3, dtype=torch.long),
            joint_gru.initial_state(3),
            torch.ones(3, dtype=torch.bool),
        )
    with pytest.raises(ValueError, match="TRPOConfig.scheme"):
        TRPOConfig(scheme="pooled")


# ------------------------------------------------------------------------------------------------
# learning the probe tasks


def _probe_run(tmp_path, capsys, scheme: str, policy: str, options: dict, **kw: Any) -> dict:
    settings: dict[str, Any] = dict(
        env="probe",
        env_options=options,
        scheme=scheme,
        policy=policy,
        num_envs=16,
        batch_size=512,
        iterations=30,
        max_kl=0.05,
        gamma=0.9,
        gae_lambda=0.95,
        hidden=(32,),
        eval_episodes=32,
        eval_deterministic=True,
        log_every=10**6,
        progress=False,
        torch_threads=1,  # small nets: thread hand-offs cost more than they save
        run_dir=str(tmp_path / "run"),
    )
    settings.update(kw)
    result = train.train(*configs(**settings))
    capsys.readouterr()
    return result


@pytest.mark.parametrize(
    "scheme, policy, options",
    [
        ("shared", "mlp", {}),
        ("concurrent", "mlp", {}),
        ("centralized", "mlp", {}),
        ("shared", "cnn", {"image": True}),
        ("shared", "mlp", {"continuous": True}),
        ("concurrent", "mlp", {"continuous": True}),
        ("centralized", "mlp", {"continuous": True}),
        ("shared", "gru", {"memory": True}),
        ("centralized", "gru", {"memory": True}),
    ],
)
def test_scheme_and_policy_learn_the_probe_optimum(
    probe, tmp_path, capsys, scheme, policy, options
):
    # 2 agents x 4 steps, reward 1 per correct step: optimum 8 (memory: the 3 later steps, 6).
    optimum = 2 * (3 if options.get("memory") else 4)
    result = _probe_run(tmp_path, capsys, scheme, policy, options)
    ret = result["eval"]["mean_return"]
    random_ret = result["eval"]["random"]["mean_return"]
    assert ret >= 0.9 * optimum, (ret, random_ret)
    assert random_ret < 0.6 * optimum  # the probe is not solved by chance


def test_concurrent_gru_learns_the_memory_probe(probe, tmp_path, capsys):
    # Also covers the grouped TRPO step's finite-difference Fisher-vector products.
    result = _probe_run(
        tmp_path, capsys, "concurrent", "gru", {"memory": True}, batch_size=128, iterations=12,
        max_kl=0.1, num_envs=8, fvp="finite_difference",
    )  # fmt: skip
    assert result["eval"]["mean_return"] >= 0.9 * 6


def test_memory_probe_defeats_a_feed_forward_policy(probe, tmp_path, capsys):
    # The control of the GRU case: without memory the later steps are guesses (1/3 correct).
    result = _probe_run(tmp_path, capsys, "shared", "mlp", {"memory": True})
    assert result["eval"]["mean_return"] < 0.6 * 6


def test_trainer_runs_a_task_without_a_reward_mix(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(registry.TASKS, "team", TEAM_SPEC)
    result = _probe_run(tmp_path, capsys, "shared", "mlp", {}, env="team", iterations=2)
    assert result["iteration"] == 2
    with pytest.raises(TypeError, match="unknown team probe option"):
        _probe_run(tmp_path / "bad", capsys, "shared", "mlp", {"colour": 1}, env="team")


def test_shared_policy_plays_any_agent_count():
    # Parameter sharing: the weights do not depend on the agent count, so the curriculum's
    # lessons (other counts) run the same policy; each agent's row is the base policy's.
    torch.manual_seed(0)
    policy = build_scheme_policy("shared", "mlp", OBS, DISCRETE, 2)
    obs = torch.randn(4, 3, 5)
    assert torch.allclose(policy(obs).logits, policy.base(obs).logits)
    gru = build_scheme_policy("shared", "gru", OBS, DISCRETE, 2)
    assert gru.initial_state(4, 5).shape == (4, 5, gru.hidden_size)
    assert gru.initial_state(4).shape == (4, 2, gru.hidden_size)
