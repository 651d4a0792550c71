"""PS-DDPG: the squashed actor, TD targets against hand-worked numbers, soft target updates,
per-agent Ornstein-Uhlenbeck noise, the probe optimum, a short Multi-Walker run, resume, and
the task check."""

from __future__ import annotations

import io
import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from madrl_fast import registry, train
from madrl_fast.algos.base import EnvSpec
from madrl_fast.algos.ddpg import Actor, ActorPolicy, DDPGConfig, DDPGLearner, OUNoiseActor
from madrl_fast.evaluate import evaluate_policy
from madrl_fast.replay import ReplayBuffer
from madrl_fast.seeding import EVAL_SEED_KEY, seed_for
from tests.offpolicy_helpers import (
    HAND_NEXT,
    batch_of,
    hand_rollout,
    metric_rows,
    params_of,
    resume_config,
    run_quiet,
)
from tests.probe_env import PROBE_SPEC
from tests.train_helpers import assert_same_state, learner_configs

OBS1 = gym.spaces.Box(0.0, 1000.0, (1,), np.float32)
BOX1 = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
SMALL = dict(hidden=(8, 8), learning_starts=0, capacity=100, batch_size=4)


def _learner(action_space=BOX1, **overrides) -> DDPGLearner:
    torch.manual_seed(0)
    config = DDPGConfig(**{**SMALL, **overrides})
    return DDPGLearner(config, EnvSpec(OBS1, action_space, 2), seed=0)


# ------------------------------------------------------------------------------------------------
# networks and targets


def test_actor_is_squashed_into_the_action_box():
    box = gym.spaces.Box(np.array([-2, 0], np.float32), np.array([2, 1], np.float32))
    torch.manual_seed(0)
    actor = Actor((3,), box, (16,))
    with torch.no_grad():
        actor.net[-1].weight.zero_()
        actor.net[-1].bias.zero_()
    torch.testing.assert_close(actor(torch.randn(5, 3)), torch.tensor([[0.0, 0.5]] * 5))
    with torch.no_grad():
        actor.net[-1].bias.copy_(torch.tensor([50.0, -50.0]))
    torch.testing.assert_close(actor(torch.randn(2, 4, 3)), torch.tensor([[[2.0, 0.0]] * 4] * 2))
    with torch.no_grad():
        actor.net[-1].weight.normal_(0, 100)
    out = actor(torch.randn(1000, 3) * 10)
    assert (out[:, 0].abs() <= 2).all() and (out[:, 1] >= 0).all() and (out[:, 1] <= 1).all()


def _set_hand_networks(learner: DDPGLearner) -> None:
    """hidden (1,): critic target Q(o, a) = relu(o + a); actor target mu(o) = 0.5."""
    with torch.no_grad():
        layer = learner.critic_target.rest[0]  # [o, a] -> 1 unit
        layer.weight.fill_(1.0)
        layer.bias.zero_()
        out = learner.critic_target.rest[2]
        out.weight.fill_(1.0)
        out.bias.zero_()
        last = learner.actor_target.net[-1]
        last.weight.zero_()
        last.bias.fill_(math.atanh(0.5))


def test_td_targets_of_a_rollout_with_termination_truncation_and_final_obs():
    learner = _learner(hidden=(1,), gamma=0.5, reward_scale=0.1)
    _set_hand_networks(learner)
    buf = hand_rollout(action_shape=(1,))
    replay = ReplayBuffer(100, (1,), (1,), np.float32)
    n = replay.add_rollout(buf)
    y = learner.targets(
        torch.from_numpy(replay.rewards[:n]),
        torch.from_numpy(replay.next_obs[:n]),
        torch.from_numpy(replay.terminated[:n]),
    ).reshape(3, 2, 2)
    # y = 0.1 r + 0.5 * Q'(o', mu'(o')) = 0.1 r + 0.5 (o' + 0.5), no bootstrap where terminated.
    expected = 0.1 * buf.rewards + 0.5 * (HAND_NEXT + 0.5)
    expected[2, 0] = 0.1 * buf.rewards[2, 0]
    np.testing.assert_allclose(y[0, 1].numpy(), [0.01 + 0.5 * 901.5, 0.011 + 0.5 * 902.5])
    np.testing.assert_allclose(y.numpy(), expected, rtol=1e-6)


def test_soft_target_updates_of_actor_and_critic():
    learner = _learner(tau=0.25, updates_per_step=1 / 3)
    old = {name: params_of(getattr(learner, name)) for name in ("actor_target", "critic_target")}
    learner.update(batch_of(hand_rollout(action_shape=(1,))))  # one gradient step
    assert learner.gradient_steps == 1
    for target, online in (("actor_target", "actor_net"), ("critic_target", "critic")):
        pairs = zip(getattr(learner, target).parameters(), old[target], strict=True)
        for (t, before), p in zip(pairs, getattr(learner, online).parameters(), strict=True):
            torch.testing.assert_close(t, before + 0.25 * (p.detach() - before))
            assert not torch.equal(t, before)


def test_one_gradient_step_moves_the_actor_up_the_critic():
    learner = _learner(hidden=(16, 16), actor_lr=1e-2, updates_per_step=1 / 3)
    buf = hand_rollout(action_shape=(1,))
    learner.replay.add_rollout(buf)
    obs = torch.from_numpy(learner.replay.obs[:12])

    def q_of_mu() -> float:
        with torch.no_grad():
            return learner.critic(obs, learner.actor_net(obs)).mean().item()

    # Freeze the critic's step (lr 0) so that only the actor's changes Q(o, mu(o)).
    for group in learner.critic_optimizer.param_groups:
        group["lr"] = 0.0
    before = q_of_mu()
    learner.replay.rng = np.random.default_rng(0)
    learner.update(batch_of(buf))
    assert q_of_mu() > before


# ------------------------------------------------------------------------------------------------
# exploration


class _ZeroPolicy(torch.nn.Module):
    recurrent = False

    def forward(self, obs):
        from madrl_fast.algos.ddpg import Deterministic

        return Deterministic(torch.zeros(*obs.shape[:2], 2))


BOX2 = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)


def test_ou_noise_is_per_agent_mean_reverting_and_reset_per_env():
    torch.manual_seed(0)
    actor = OUNoiseActor(_ZeroPolicy(), BOX2, theta=0.15, sigma=0.2)
    obs = np.zeros((3, 4, 1), np.float32)
    first, log_probs = actor.act(obs)
    assert first.shape == (3, 4, 2) and first.dtype == np.float32 and not log_probs.any()
    assert len(np.unique(first.round(6))) == first.size  # every agent and value its own draw
    x = actor.noise_state.clone()
    actor.sigma = 0.0  # no new noise: the state only reverts towards 0
    second, _ = actor.act(obs)
    np.testing.assert_allclose(second, np.clip(0.85 * x.numpy(), -1, 1), rtol=1e-6)
    actor.reset(np.array([False, True, False]))
    assert not actor.noise_state[1].any() and actor.noise_state[0].abs().sum() > 0
    actor.reset()
    assert not actor.noise_state.any()
    # Large noise is clipped to the box.
    actor.sigma = 100.0
    assert np.abs(actor.act(obs)[0]).max() == 1.0


def test_ou_state_is_the_actor_carry():
    torch.manual_seed(0)
    actor = OUNoiseActor(_ZeroPolicy(), BOX2, theta=0.15, sigma=0.3)
    obs = np.zeros((2, 3, 1), np.float32)
    assert actor.carry_state() is None
    actor.act(obs)
    saved, rng = actor.carry_state(), torch.get_rng_state()
    expected = actor.act(obs)[0]
    restored = OUNoiseActor(_ZeroPolicy(), BOX2, theta=0.15, sigma=0.3)
    restored.load_carry_state(saved)
    torch.set_rng_state(rng)
    np.testing.assert_array_equal(restored.act(obs)[0], expected)


def test_learner_actors():
    learner = _learner(action_space=BOX2)
    assert isinstance(learner.actor("stochastic"), OUNoiseActor)
    gaussian = _learner(action_space=BOX2, noise="gaussian", noise_sigma=0.2)
    actor = gaussian.actor("stochastic")
    assert actor.mode == "noise" and actor.noise_std == 0.2
    greedy = learner.actor("deterministic")
    obs = np.random.default_rng(0).uniform(0, 1, (2, 2, 1)).astype(np.float32)
    with torch.no_grad():
        mu = learner.actor_net(torch.from_numpy(obs)).numpy()
    np.testing.assert_array_equal(greedy(obs), mu)
    assert isinstance(learner.policy, ActorPolicy)
    with pytest.raises(ValueError, match="mode"):
        learner.actor("epsilon_greedy")


def test_metrics_rows_have_the_declared_fields():
    learner = _learner()
    row = learner.update(batch_of(hand_rollout(action_shape=(1,))))
    assert set(row) == set(DDPGLearner.metric_fields)
    assert row["gradient_steps"] == 3 and math.isfinite(row["critic_loss"])
    assert row["noise_sigma"] == 0.3


def test_state_dict_restores_networks_targets_optimisers_and_counters():
    learner = _learner(save_replay=True)
    for _ in range(3):
        learner.update(batch_of(hand_rollout(action_shape=(1,))))
    data = io.BytesIO()
    torch.save(learner.state_dict(), data)  # as in a checkpoint
    data.seek(0)
    other = _learner(save_replay=True)
    other.load_state_dict(torch.load(data, weights_only=True))
    assert_same_state(other.state_dict(), learner.state_dict())
    assert other.gradient_steps == 9 and other.env_steps == 18
    a = learner.update(batch_of(hand_rollout(action_shape=(1,))))
    b = other.update(batch_of(hand_rollout(action_shape=(1,))))
    assert a["critic_loss"] == b["critic_loss"] and a["actor_loss"] == b["actor_loss"]
    assert_same_state(other.state_dict(), learner.state_dict())


# ------------------------------------------------------------------------------------------------
# the task check


def test_ddpg_refuses_a_discrete_task(tmp_path, capsys):
    with pytest.raises(ValueError, match="DDPG needs Box.*--algo dqn"):
        DDPGLearner(DDPGConfig(), EnvSpec(OBS1, gym.spaces.Discrete(5), 2), seed=0)
    run_dir = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        train.main(["--algo", "ddpg", "--env", "pursuit", "--run-dir", str(run_dir)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "DDPG needs Box (continuous) actions" in err
    assert not run_dir.exists()
    with pytest.raises(ValueError, match="bounded"):
        DDPGLearner(DDPGConfig(), EnvSpec(OBS1, gym.spaces.Box(-np.inf, np.inf, (2,)), 2), 0)


# ------------------------------------------------------------------------------------------------
# learning


def test_ddpg_reaches_the_probe_optimum(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(registry.TASKS, "probe", PROBE_SPEC)
    # 2 agents x 4 steps, reward 1 - mean squared distance to the +-1 target: optimum 8.
    result = run_quiet(
        learner_configs(
            DDPGConfig, env="probe", env_options=dict(continuous=True), num_envs=8,
            iterations=25, eval_episodes=16, eval_deterministic=True, progress=False,
            run_dir=str(tmp_path / "run"), hidden=(64,), collect_steps=5, updates_per_step=8.0,
            learning_starts=200, capacity=4000, gamma=0.5, reward_scale=1.0, tau=0.05,
            actor_lr=2e-3, critic_lr=2e-3, batch_size=64,
        ),
        capsys,
    )  # fmt: skip
    assert result["eval"]["mean_return"] >= 0.9 * 8, result["eval"]["returns"]
    assert result["eval"]["random"]["mean_return"] < 0


def test_short_multiwalker_runs_improve_the_return(tmp_path, capsys):
    # 200-step episodes of 2 walkers; the untrained actor (mu ~ 0, the walkers crouched from
    # the reset step) falls after about 115 steps, the trained one learns to stay up.  Faster
    # settings than the defaults (tau, actor lr, batch), for 3 450-gradient-step runs.  One
    # short DDPG run is a gamble (measured on seeds 0-3: after 25 iterations -89, -57, -2, -18
    # against -43, -55, -43, -43 untrained; after 50: 1, -54, -1, -7), so the mean over three
    # seeds is what must improve.
    trained, untrained = [], []
    for seed in (0, 1, 2):
        run, config = learner_configs(
            DDPGConfig, env="multiwalker", env_options=dict(max_cycles=200), num_envs=8,
            iterations=50, eval_episodes=8, eval_deterministic=True, progress=False,
            run_dir=str(tmp_path / f"run{seed}"), hidden=(64, 64), batch_size=128,
            actor_lr=1e-3, tau=0.05, collect_steps=25, updates_per_step=3.0,
            learning_starts=1000, noise="gaussian", noise_sigma=0.1, reward_scale=0.1,
            seed=seed, torch_threads=1,
        )  # fmt: skip
        trained.append(run_quiet((run, config), capsys)["eval"]["mean_return"])
        # The same episodes with the untrained actor (the run's initialisation).
        with run.make_env(8) as env:
            torch.manual_seed(run.seed)
            actor = DDPGLearner(config, EnvSpec.of(env), run.seed).actor("deterministic")
            before = evaluate_policy(env, actor, 8, seed_for(run.seed, EVAL_SEED_KEY))
        untrained.append(before["mean_return"])
    assert np.mean(trained) > np.mean(untrained) + 15.0, (trained, untrained)


# ------------------------------------------------------------------------------------------------
# resume

TINY_WATERWORLD = dict(n_pursuers=2, n_evaders=2, n_poison=2, n_coop=1, n_sensors=4, max_cycles=5)


def _tiny_run(run_dir, **overrides):
    settings = dict(
        env="waterworld", env_options=dict(TINY_WATERWORLD), num_envs=3, iterations=4, seed=3,
        env_reset_every=3, eval_episodes=3, progress=False, run_dir=str(run_dir),
        hidden=(16, 16), collect_steps=4, learning_starts=20, capacity=60, batch_size=8,
        save_replay=True,
    )  # fmt: skip
    settings.update(overrides)
    return learner_configs(DDPGConfig, **settings)


@pytest.mark.parametrize("noise", ["ou", "gaussian"])
def test_resume_continues_bit_for_bit(tmp_path, capsys, noise):
    run_quiet(_tiny_run(tmp_path / "full", noise=noise), capsys)
    run_quiet(_tiny_run(tmp_path / "split", noise=noise, iterations=1), capsys)
    resumed = run_quiet(resume_config(tmp_path / "split"), capsys)
    assert resumed["iteration"] == 4
    full, split = train.load_run(tmp_path / "full"), train.load_run(tmp_path / "split")
    assert_same_state(full["checkpoint"]["learner"], split["checkpoint"]["learner"])
    assert_same_state(full["checkpoint"]["source"], split["checkpoint"]["source"])
    assert metric_rows(tmp_path / "full") == metric_rows(tmp_path / "split")
    full_eval = json.loads((tmp_path / "full" / "eval.json").read_text())
    assert resumed["eval"]["returns"] == full_eval["returns"]


def test_resume_differs_without_the_ou_state(tmp_path, capsys, monkeypatch):
    # Guards the OU case above: the noise state carried across the kill matters.
    run_quiet(_tiny_run(tmp_path / "full"), capsys)
    run_quiet(_tiny_run(tmp_path / "split", iterations=1), capsys)
    monkeypatch.setattr(OUNoiseActor, "load_carry_state", lambda self, carry: None)
    run_quiet(resume_config(tmp_path / "split"), capsys)
    full = train.load_run(tmp_path / "full")["checkpoint"]["learner"]["networks"]["actor"]
    split = train.load_run(tmp_path / "split")["checkpoint"]["learner"]["networks"]["actor"]
    assert not all(torch.equal(full[k], split[k]) for k in full)
