"""PS-DQN: TD targets against hand-worked numbers, target-network updates, the epsilon schedule
and update ratio, the probe optimum, a short Pursuit run, resume, and the task check."""

from __future__ import annotations

import io
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from madrl_fast import registry, train
from madrl_fast.algos.base import EnvSpec
from madrl_fast.algos.dqn import DQNConfig, DQNLearner, td_targets
from madrl_fast.replay import ReplayBuffer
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
SMALL = dict(hidden=(8,), learning_starts=0, capacity=100, batch_size=4)


def _learner(**overrides) -> DQNLearner:
    torch.manual_seed(0)
    config = DQNConfig(**{**SMALL, **overrides})
    return DQNLearner(config, EnvSpec(OBS1, gym.spaces.Discrete(2), 2), seed=0)


def _set_linear_q(net: torch.nn.Module) -> None:
    """hidden (1,): Q(o) = [1 * relu(o), 2 * relu(o)]."""
    first, last = net.net[0], net.net[2]
    with torch.no_grad():
        first.weight.fill_(1.0)
        first.bias.zero_()
        last.weight.copy_(torch.tensor([[1.0], [2.0]]))
        last.bias.zero_()


# ------------------------------------------------------------------------------------------------
# TD targets


def test_td_targets_by_hand():
    rewards = torch.tensor([1.0, 2.0, 3.0])
    terminated = torch.tensor([False, True, False])
    target_q = torch.tensor([[1.0, 5.0], [2.0, 2.0], [4.0, 0.0]])
    online_q = torch.tensor([[3.0, 0.0], [0.0, 1.0], [0.0, 9.0]])
    # max: 1 + 0.5 * 5, 2 (terminal), 3 + 0.5 * 4
    classic = td_targets(rewards, terminated, target_q, None, gamma=0.5)
    torch.testing.assert_close(classic, torch.tensor([3.5, 2.0, 5.0]))
    # double: the online argmax (0, 1, 1) valued by the target: 1, (2), 0
    double = td_targets(rewards, terminated, target_q, online_q, gamma=0.5)
    torch.testing.assert_close(double, torch.tensor([1.5, 2.0, 3.0]))
    scaled = td_targets(rewards, terminated, target_q, None, gamma=0.5, reward_scale=0.1)
    torch.testing.assert_close(scaled, torch.tensor([2.6, 0.2, 2.3]))


@pytest.mark.parametrize("double", [False, True])
def test_learner_targets_of_a_rollout_with_termination_truncation_and_final_obs(double):
    learner = _learner(hidden=(1,), gamma=0.5, double=double)
    _set_linear_q(learner.q)
    _set_linear_q(learner.target)
    buf = hand_rollout()
    replay = ReplayBuffer(100, (1,))
    n = replay.add_rollout(buf)
    y = learner.targets(
        torch.from_numpy(replay.rewards[:n]),
        torch.from_numpy(replay.next_obs[:n]),
        torch.from_numpy(replay.terminated[:n]),
    ).reshape(3, 2, 2)
    # max_a Q(o') = 2 o' (both networks agree, so double DQN gives the same numbers).
    expected = buf.rewards + 0.5 * 2 * HAND_NEXT
    expected[2, 0] = buf.rewards[2, 0]  # terminated: no bootstrap from final_obs 800, 801
    # The truncated env 1 at t = 0 bootstraps from its final_obs: 0.1 + 901, 0.11 + 902.
    np.testing.assert_allclose(y[0, 1].numpy(), [0.1 + 901, 0.11 + 902], rtol=1e-6)
    np.testing.assert_allclose(y.numpy(), expected, rtol=1e-6)


def test_double_dqn_takes_the_online_argmax():
    learner = _learner(hidden=(1,), gamma=1.0, double=True)
    _set_linear_q(learner.target)  # target: Q = [o, 2o]
    _set_linear_q(learner.q)
    with torch.no_grad():
        learner.q.net[2].weight[:] = torch.tensor([[2.0], [1.0]])  # online prefers action 0
    y = learner.targets(torch.zeros(1), torch.tensor([[3.0]]), torch.tensor([False]))
    assert y.item() == 3.0  # the target's value of action 0, not its max 6
    learner.config.double = False
    assert learner.targets(torch.zeros(1), torch.tensor([[3.0]]), torch.tensor([False])) == 6.0


# ------------------------------------------------------------------------------------------------
# target updates, schedule, update ratio


def test_hard_target_update_every_k_gradient_steps():
    learner = _learner(target_update_every=3, collect_steps=1, updates_per_step=1.0)
    start = params_of(learner.target)
    buf = hand_rollout()
    for step in range(1, 7):
        learner.update(batch_of(buf))  # T = 3 steps of the vector env: 3 gradient steps
        assert learner.gradient_steps == 3 * step
        for t, q in zip(learner.target.parameters(), learner.q.parameters(), strict=True):
            assert torch.equal(t, q)  # copied at every 3rd step, the last step of the update
    assert not all(torch.equal(a, b) for a, b in zip(start, params_of(learner.target), strict=True))
    learner = _learner(target_update_every=4)
    learner.update(batch_of(buf))  # 3 steps: no copy yet
    assert all(torch.equal(a, b) for a, b in zip(start, params_of(learner.target), strict=True))


def test_soft_target_update():
    learner = _learner(target_update_every=1, tau=0.25, updates_per_step=1 / 3)
    old_target = params_of(learner.target)
    learner.update(batch_of(hand_rollout()))  # 3 * 1/3 = 1 gradient step
    assert learner.gradient_steps == 1
    for t, old, q in zip(
        learner.target.parameters(), old_target, learner.q.parameters(), strict=True
    ):
        torch.testing.assert_close(t, old + 0.25 * (q.detach() - old))


def test_epsilon_schedule_drives_the_bound_actor_and_warm_up_gates_learning():
    learner = _learner(epsilon_decay_steps=12, epsilon_end=0.1, learning_starts=20)
    actor = learner.actor("stochastic")
    assert actor.mode == "epsilon_greedy" and actor.epsilon == 1.0
    buf = hand_rollout()  # 3 steps x 2 envs = 6 env steps, 12 rows
    row = learner.update(batch_of(buf))
    assert row["epsilon"] == 1.0  # the batch was collected with epsilon 1
    assert actor.epsilon == pytest.approx(1.0 - 0.9 * 6 / 12)  # the next batch's
    assert row["gradient_steps"] == 0 and np.isnan(row["loss"])  # 12 rows < learning_starts
    row = learner.update(batch_of(buf))
    assert row["gradient_steps"] == 3 and np.isfinite(row["loss"]) and row["replay_size"] == 24
    assert actor.epsilon == pytest.approx(0.1) and row["env_steps"] == 12
    learner.update(batch_of(buf))
    assert actor.epsilon == pytest.approx(0.1)  # stays at the end value
    assert learner.actor("deterministic").mode == "deterministic"


def test_fractional_update_ratio_carries_over():
    learner = _learner(updates_per_step=0.5)
    steps = [learner.update(batch_of(hand_rollout()))["gradient_steps"] for _ in range(4)]
    assert steps == [1, 3, 4, 6]  # 1.5 per iteration of 3 steps


def test_metrics_rows_have_the_declared_fields():
    learner = _learner()
    row = learner.update(batch_of(hand_rollout()))
    assert set(row) == set(DQNLearner.metric_fields)
    assert row["env_steps_per_s"] > 0 and row["gradient_steps_per_s"] > 0


def test_state_dict_restores_networks_targets_optimiser_and_counters():
    learner = _learner(save_replay=True)
    for _ in range(3):
        learner.update(batch_of(hand_rollout()))
    other = _learner(save_replay=True)
    data = io.BytesIO()
    torch.save(learner.state_dict(), data)  # as in a checkpoint
    data.seek(0)
    other.load_state_dict(torch.load(data, weights_only=True))
    assert_same_state(other.state_dict(), learner.state_dict())
    assert other.env_steps == 18 and other.gradient_steps == 9 and other.iterations == 3
    # Both continue identically: same minibatches, same steps.
    a, b = learner.update(batch_of(hand_rollout())), other.update(batch_of(hand_rollout()))
    assert a["loss"] == b["loss"]
    assert_same_state(other.state_dict(), learner.state_dict())


# ------------------------------------------------------------------------------------------------
# the task check


def test_dqn_refuses_a_continuous_task(tmp_path, capsys):
    with pytest.raises(ValueError, match="DQN needs Discrete actions.*--algo ddpg"):
        DQNLearner(DQNConfig(), EnvSpec(OBS1, gym.spaces.Box(-1, 1, (2,)), 2), seed=0)
    run_dir = tmp_path / "run"
    with pytest.raises(SystemExit) as exit_info:
        train.main(["--algo", "dqn", "--env", "multiwalker", "--run-dir", str(run_dir)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "DQN needs Discrete actions" in err
    assert not run_dir.exists()


# ------------------------------------------------------------------------------------------------
# learning


def test_dqn_reaches_the_probe_optimum(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(registry.TASKS, "probe", PROBE_SPEC)
    # 2 agents x 4 steps, reward 1 per correct action: optimum 8, random 8 / 3.
    result = run_quiet(
        learner_configs(
            DQNConfig, env="probe", num_envs=8, iterations=40, eval_episodes=16,
            eval_deterministic=True, progress=False, run_dir=str(tmp_path / "run"),
            hidden=(32,), collect_steps=5, updates_per_step=2.0, learning_starts=200,
            capacity=4000, epsilon_decay_steps=800, target_update_every=20, gamma=0.5,
        ),
        capsys,
    )  # fmt: skip
    assert result["eval"]["mean_return"] == 8.0, result["eval"]["returns"]
    assert result["eval"]["random"]["mean_return"] < 4.0


# 8x8 map, 3 pursuers, 8 evaders caught by 2 pursuers on their cell, 50-step episodes.
LEARNING_ENV = dict(
    x_size=8, y_size=8, n_pursuers=3, n_evaders=8, max_cycles=50, obs_range=5,
    surround=False, n_catch=2,
)  # fmt: skip


def test_short_pursuit_run_improves_the_return(tmp_path, capsys):
    # One 50-step episode of 8 envs per iteration; epsilon reaches 0.05 at iteration 15.
    result = run_quiet(
        learner_configs(
            DQNConfig, env="pursuit", env_options=dict(LEARNING_ENV), num_envs=8,
            iterations=25, eval_episodes=24, eval_deterministic=True, progress=False,
            run_dir=str(tmp_path / "run"), hidden=(64,), collect_steps=50,
            learning_starts=2000, epsilon_decay_steps=6000, target_update_every=200,
        ),
        capsys,
    )  # fmt: skip
    returns = [r["global_return"] for r in metric_rows(tmp_path / "run")]
    first, last = np.mean(returns[:5]), np.mean(returns[-5:])
    assert last > first + 3.0, [round(r, 1) for r in returns]
    evaluation = result["eval"]
    assert evaluation["mean_return"] > evaluation["random"]["mean_return"] + 3.0


# ------------------------------------------------------------------------------------------------
# resume


TINY_PURSUIT = dict(x_size=6, y_size=6, n_pursuers=2, n_evaders=2, max_cycles=5, obs_range=3)


def _tiny_run(run_dir, **overrides):
    settings = dict(
        env="pursuit", env_options=dict(TINY_PURSUIT), num_envs=3, iterations=4, seed=3,
        env_reset_every=3, eval_episodes=3, progress=False, run_dir=str(run_dir),
        hidden=(16,), collect_steps=4, learning_starts=20, capacity=60, batch_size=8,
        target_update_every=5, epsilon_decay_steps=40,
    )  # fmt: skip
    settings.update(overrides)
    return learner_configs(DQNConfig, **settings)


@pytest.mark.parametrize("killed_after", [1, 2])
def test_resume_with_the_saved_replay_continues_bit_for_bit(tmp_path, capsys, killed_after):
    run_quiet(_tiny_run(tmp_path / "full", save_replay=True), capsys)
    run_quiet(_tiny_run(tmp_path / "split", save_replay=True, iterations=killed_after), capsys)
    resumed = run_quiet(resume_config(tmp_path / "split"), capsys)
    assert resumed["iteration"] == 4
    full, split = train.load_run(tmp_path / "full"), train.load_run(tmp_path / "split")
    assert_same_state(full["checkpoint"]["learner"], split["checkpoint"]["learner"])
    assert metric_rows(tmp_path / "full") == metric_rows(tmp_path / "split")
    assert full["learner"].replay.size == 60  # the ring wrapped (4 x 4 x 3 x 2 = 96 rows)
    assert (
        resumed["eval"]["returns"]
        == json.loads((tmp_path / "full" / "eval.json").read_text())["returns"]
    )


def test_resume_without_the_saved_replay_refills_it(tmp_path, capsys):
    common = dict(learning_starts=30)  # one iteration adds 4 x 3 x 2 = 24 rows
    run_quiet(_tiny_run(tmp_path / "full", **common), capsys)
    run_quiet(_tiny_run(tmp_path / "split", iterations=2, **common), capsys)
    saved = train.load_run(tmp_path / "split")["checkpoint"]["learner"]
    assert "rows" not in saved["replay"]
    run_quiet(resume_config(tmp_path / "split"), capsys)
    full, split = metric_rows(tmp_path / "full"), metric_rows(tmp_path / "split")
    assert full[:2] == split[:2]
    assert [r["replay_size"] for r in split] == [24, 48, 24, 48]  # refilled from empty
    # No gradient step until the refilled replay holds learning_starts rows again.
    assert split[2]["gradient_steps"] == split[1]["gradient_steps"] > 0
    assert split[3]["gradient_steps"] > split[2]["gradient_steps"]
    assert [r["env_steps"] for r in split] == [12, 24, 36, 48]  # the counters continued
    # The continuation differs from the uninterrupted run (whose replay kept its rows).
    full_state = train.load_run(tmp_path / "full")["checkpoint"]["learner"]["networks"]["q"]
    split_state = train.load_run(tmp_path / "split")["checkpoint"]["learner"]["networks"]["q"]
    assert not all(torch.equal(full_state[k], split_state[k]) for k in full_state)


def test_cli_flags_shared_by_several_learners_go_to_the_chosen_one():
    run, config = train.parse_args(
        ["--algo", "dqn", "--batch-size", "64", "--hidden", "32", "--capacity", "1000",
         "--no-double", "--epsilon-decay-steps", "5"]
    )  # fmt: skip
    assert run.algo == "dqn" and isinstance(config, DQNConfig)
    assert (config.batch_size, config.hidden, config.capacity) == (64, (32,), 1000)
    assert config.double is False and config.epsilon_decay_steps == 5
    assert train.parse_args(["--batch-size", "240"])[1].batch_size == 240  # TRPO's
    help_text = " ".join(train.build_parser().format_help().split())
    assert "dqn options (with --algo dqn):" in help_text
    assert "ddpg, dqn: Replay rows per gradient step (paper: 32). (default: 32)" in help_text
    assert "(defaults: ddpg 500000, dqn 200000)" in help_text


@pytest.mark.parametrize(
    "argv", [["--capacity", "10"], ["--algo", "ddpg", "--epsilon-end", "0.1"],
             ["--algo", "dqn", "--tau", "0"]]
)  # fmt: skip
def test_cli_refuses_flags_of_other_learners_and_bad_values(argv, capsys):
    with pytest.raises(SystemExit):
        train.parse_args(argv)
    assert "error" in capsys.readouterr().err
