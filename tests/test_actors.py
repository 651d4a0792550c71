"""Actors: the four ways a policy is played, their errors, and the recurrent carry."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from madrl_fast.actors import TorchActor
from madrl_fast.algos.base import ALGOS, EnvSpec, learner_class
from madrl_fast.algos.trpo import TRPOConfig, TRPOLearner
from madrl_fast.schemes import build_scheme_policy

OBS = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
DISCRETE = gym.spaces.Discrete(5)
BOX = gym.spaces.Box(-0.5, 0.5, (3,), np.float32)


def _policy(action_space, kind="mlp"):
    torch.manual_seed(0)
    return build_scheme_policy("shared", kind, OBS, action_space, 2, (8,))


def _obs(envs=64):
    return np.random.default_rng(0).uniform(-1, 1, (envs, 2, 6)).astype(np.float32)


def test_deterministic_plays_the_mode_and_stochastic_samples():
    policy, obs = _policy(DISCRETE), _obs()
    mode = policy(torch.from_numpy(obs)).mode.detach().numpy()
    greedy = TorchActor(policy, DISCRETE, "deterministic")
    assert np.array_equal(greedy(obs), mode) and greedy(obs).dtype == np.int32
    sampled = TorchActor(policy, DISCRETE, "stochastic")(obs)
    assert not np.array_equal(sampled, mode)  # 128 draws from a near-uniform head


def test_epsilon_greedy_replaces_a_share_of_greedy_actions():
    policy, obs = _policy(DISCRETE), _obs(envs=2000)
    mode = policy(torch.from_numpy(obs)).mode.detach().numpy()
    generator = torch.Generator().manual_seed(1)
    actor = TorchActor(policy, DISCRETE, "epsilon_greedy", epsilon=0.5, generator=generator)
    actions, log_probs = actor.act(obs)
    changed = (actions != mode).mean()
    # A random action differs from the greedy one with probability 4/5: 0.5 * 0.8 = 0.4.
    assert 0.36 < changed < 0.44
    assert log_probs.shape == (2000, 2)
    assert np.array_equal(TorchActor(policy, DISCRETE, "epsilon_greedy", epsilon=0.0)(obs), mode)


def test_noise_perturbs_the_mean_within_the_box():
    policy, obs = _policy(BOX), _obs(envs=500)
    mean = policy(torch.from_numpy(obs)).mode.detach().numpy()
    actor = TorchActor(policy, BOX, "noise", noise_std=0.2)
    actions = actor(obs)
    assert actions.dtype == np.float32 and actions.shape == (500, 2, 3)
    assert (actions >= BOX.low).all() and (actions <= BOX.high).all()
    inside = np.abs(mean) < 0.1  # far from the bounds: the noise is seen unclipped
    assert 0.15 < np.std((actions - mean)[inside]) < 0.25


@pytest.mark.parametrize(
    "space, mode, options, match",
    [
        (BOX, "epsilon_greedy", {}, "Discrete"),
        (DISCRETE, "noise", {}, "Box"),
        (DISCRETE, "greedy", {}, "mode must be one of"),
        (DISCRETE, "epsilon_greedy", {"epsilon": 1.5}, "epsilon"),
        (BOX, "noise", {"noise_std": -1.0}, "noise_std"),
    ],
)
def test_bad_actor_arguments(space, mode, options, match):
    with pytest.raises(ValueError, match=match):
        TorchActor(_policy(space), space, mode, **options)


def test_recurrent_carry_resets_per_env_and_round_trips():
    policy, obs = _policy(DISCRETE, "gru"), _obs(envs=3)
    actor = TorchActor(policy, DISCRETE, "deterministic")
    actor.act(obs)
    actor.act(obs)
    saved = actor.carry_state()
    assert saved["state"].shape[:2] == (3, 2) and not saved["pending_reset"].any()
    actor.reset(np.array([False, True, False]))
    assert actor.pending_reset.tolist() == [False, True, False]
    restored = TorchActor(policy, DISCRETE, "deterministic")
    restored.load_carry_state(saved)
    actor.load_carry_state(saved)
    assert np.array_equal(actor.act(obs)[0], restored.act(obs)[0])


def test_every_registered_learner_follows_the_protocol():
    assert ALGOS["trpo"] == "madrl_fast.algos.trpo:TRPOLearner"
    for algo in ALGOS:
        cls = learner_class(algo)
        for name in ("update", "actor", "steps_per_iteration", "state_dict", "load_state_dict"):
            assert callable(getattr(cls, name)), (algo, name)
        assert cls.metric_fields and cls.config_class
    learner = TRPOLearner(TRPOConfig(hidden=(8,)), EnvSpec(OBS, DISCRETE, 2), seed=0)
    assert learner.steps_per_iteration(16) == 750  # ceil(24000 / (16 * 2))
    state = learner.state_dict()
    other = TRPOLearner(TRPOConfig(hidden=(8,)), EnvSpec(OBS, DISCRETE, 2), seed=1)
    other.load_state_dict(state)
    obs = _obs()
    a, b = learner.actor("deterministic")(obs), other.actor("deterministic")(obs)
    assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="unknown algo"):
        learner_class("ppo")
