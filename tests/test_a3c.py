"""PS-A3C: n-step returns against hand-worked numbers, a worker's gradient against the loss
written out here, asynchronous workers solving the probe tasks, resume, interruption, worker
failures, the CLI, and a short Pursuit run."""

from __future__ import annotations

import json
import math
import multiprocessing
import signal
import threading
from typing import Any

import numpy as np
import pytest
import torch
from torch.distributions import Categorical, Independent, Normal

from madrl_fast import registry, train
from madrl_fast.algos.a3c import (
    A3CConfig,
    A3CLearner,
    A3CSource,
    SharedRMSProp,
    Worker,
    n_step_returns,
)
from madrl_fast.algos.base import EnvSpec, SourceContext
from madrl_fast.runner import RunConfig
from madrl_fast.runner.metrics import read_metrics
from madrl_fast.seeding import WORKER_SEED_KEY, seed_for
from tests.probe_env import PROBE_SPEC, ProbeEnv

RUN_FIELDS = {f for f in RunConfig.__dataclass_fields__}
TINY_PURSUIT = dict(x_size=6, y_size=6, n_pursuers=2, n_evaders=2, max_cycles=5, obs_range=3)


@pytest.fixture
def probe(monkeypatch):
    monkeypatch.setitem(registry.TASKS, "probe", PROBE_SPEC)


def configs(**settings: Any) -> tuple[RunConfig, A3CConfig]:
    run = {k: v for k, v in settings.items() if k in RUN_FIELDS}
    learner = {k: v for k, v in settings.items() if k not in RUN_FIELDS}
    return RunConfig(algo="a3c", **run), A3CConfig(**learner)


def quiet(config: tuple[RunConfig, A3CConfig | None], capsys) -> dict[str, Any]:
    result = train.train(*config)
    capsys.readouterr()
    return result


def tiny(run_dir, **overrides: Any) -> tuple[RunConfig, A3CConfig]:
    """Tiny Pursuit, 2 workers of 3 envs, 4-step segments: 2 * 3 * 2 * 4 = 48 agent-steps a
    round of segments, 96 per iteration."""
    settings: dict[str, Any] = dict(
        env_options=dict(TINY_PURSUIT),
        num_envs=3,
        workers=2,
        n_steps=4,
        hidden=(16,),
        iteration_agent_steps=96,
        iterations=3,
        eval_episodes=3,
        log_every=10**6,
        progress=False,
        run_dir=str(run_dir),
    )
    settings.update(overrides)
    return configs(**settings)


def no_workers_left() -> bool:
    """No worker thread or process of any source is alive."""
    threads = [t for t in threading.enumerate() if t.name.startswith("a3c-worker")]
    return not threads and not multiprocessing.active_children()


# ------------------------------------------------------------------------------------------------
# n-step returns


def test_n_step_returns_against_hand_worked_numbers():
    # gamma 0.9, rewards 1, 2, 3 in every env; V(obs after the segment) = 10; where an episode
    # is cut, V(final_obs) = 5.  Rows of next_values that are not read hold 99 (must not leak).
    gamma, V_last, V_final, junk = 0.9, 10.0, 5.0, 99.0
    rewards = torch.tensor([1.0, 2.0, 3.0])[:, None, None].expand(3, 5, 2).clone()
    terminated = torch.zeros(3, 5, dtype=torch.bool)
    truncated = torch.zeros(3, 5, dtype=torch.bool)
    next_values = torch.full((3, 5, 2), junk)
    next_values[2] = V_last
    terminated[1, 1] = True  # env 1: terminates at t = 1, a new episode runs at t = 2
    truncated[1, 2] = True  # env 2: cut at t = 1
    next_values[1, 2] = V_final
    terminated[2, 3] = truncated[2, 3] = True  # env 3: both at the last row: terminated wins
    next_values[2, 3] = junk
    truncated[2, 4] = True  # env 4: cut at the last row
    next_values[2, 4] = V_final
    expected = {
        0: [1 + 0.9 * (2 + 0.9 * (3 + 0.9 * 10)), 2 + 0.9 * (3 + 0.9 * 10), 3 + 0.9 * 10],
        1: [1 + 0.9 * 2, 2, 3 + 0.9 * 10],  # 2.8, 2, 12
        2: [1 + 0.9 * (2 + 0.9 * 5), 2 + 0.9 * 5, 3 + 0.9 * 10],  # 6.85, 6.5, 12
        3: [1 + 0.9 * (2 + 0.9 * 3), 2 + 0.9 * 3, 3],  # 5.23, 4.7, 3
        4: [1 + 0.9 * (2 + 0.9 * 7.5), 2 + 0.9 * 7.5, 3 + 0.9 * 5],  # 8.875, 8.75, 7.5
    }
    returns = n_step_returns(rewards, next_values, terminated, truncated, gamma)
    for env, column in expected.items():
        for agent in range(2):
            assert returns[:, env, agent].tolist() == pytest.approx(column), env
    # Without bootstrapping at truncations a cut episode ends like a terminated one.
    plain = n_step_returns(rewards, next_values, terminated, truncated, gamma, False)
    assert plain[:, 2, 0].tolist() == pytest.approx([1 + 0.9 * 2, 2, 12])
    assert plain[:, 4, 0].tolist() == pytest.approx([1 + 0.9 * (2 + 0.9 * 3), 2 + 0.9 * 3, 3])
    assert plain[:, 0].tolist() == returns[:, 0].tolist()


# ------------------------------------------------------------------------------------------------
# a worker's gradient


class TerminatingProbe(ProbeEnv):
    """The probe, except that env 0's episodes terminate at max_cycles (the others are cut)."""

    def step(self, actions):
        obs, rewards, terminated, truncated, info = super().step(actions)
        terminated, truncated = terminated.copy(), truncated.copy()
        terminated[0], truncated[0] = truncated[0], False
        return obs, rewards, terminated, truncated, info


def written_loss(net, seg, config: A3CConfig) -> torch.Tensor:
    """The loss of algos.a3c's docstring, written out per env and step with torch's
    distributions (nothing of the module under test but the network's layers)."""
    T, E, A = seg.rewards.shape
    layer, width = net.torso[0], net.width

    def torso(obs):
        return torch.tanh(obs @ layer.weight.T + layer.bias)

    def lstm(x, hc):  # the cell over one env's agents
        h, c = net.lstm(x, hc)
        return h, c

    def value(features):
        return (features @ net.value_head.weight.T + net.value_head.bias)[..., 0]

    features = torso(seg.obs)  # [T, E, A, H]
    after = {}  # (t, e) -> the LSTM (h, c) after row t
    if net.recurrent:
        rows = []
        for e in range(E):
            h, c = seg.state[e, :, :width], seg.state[e, :, width:]
            column = []
            for t in range(T):
                if seg.starts[t, e]:
                    h, c = torch.zeros_like(h), torch.zeros_like(c)
                h, c = lstm(features[t, e], (h, c))
                after[t, e] = (h, c)
                column.append(h)
            rows.append(torch.stack(column))
        features = torch.stack(rows, dim=1)
    values = value(features)

    def bootstrap(obs, t, e):  # V(obs) seen after row t of env e
        with torch.no_grad():
            x = torso(obs)
            if net.recurrent:
                x = lstm(x, after[t, e])[0]
            return value(x)

    returns = torch.zeros(T, E, A)
    for e in range(E):
        following = None
        for t in reversed(range(T)):
            if seg.terminated[t, e]:
                following = torch.zeros(A)
            elif seg.truncated[t, e]:
                following = bootstrap(seg.final_obs[t, e], t, e)
            elif t == T - 1:
                following = bootstrap(seg.last_obs[e], t, e)
            returns[t, e] = seg.rewards[t, e] + config.gamma * following
            following = returns[t, e]

    if net.discrete:
        dist = Categorical(logits=net.head.logits(features))
    else:
        mean = net.head.mean(features)
        dist = Independent(Normal(mean, net.head.log_std.exp().expand_as(mean)), 1)
    advantage = (returns - values).detach()
    policy_loss = -(dist.log_prob(seg.actions) * advantage).mean()
    value_loss = ((returns - values) ** 2).mean()
    entropy = dist.entropy().mean()
    return policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy


@pytest.mark.parametrize(
    "policy, options",
    [("mlp", {}), ("mlp", {"continuous": True}), ("lstm", {"memory": True}), ("lstm", {})],
)
def test_a_workers_gradient_is_the_gradient_of_the_written_loss(policy, options):
    # 4-step episodes, 6-step segments: rows cross terminations (env 0), cuts (envs 1, 2) and
    # run past the segment's end; the LSTM's second segment starts from a carried state.
    env = TerminatingProbe(num_envs=3, seed=0, max_cycles=4, **options)
    config = A3CConfig(policy=policy, hidden=(8,), n_steps=6, gamma=0.9, entropy_coef=0.05)
    learner = A3CLearner(config, EnvSpec.of(env), seed=0)
    worker = Worker(0, learner, env)
    worker.start(session=0)
    for segment_number in range(2):
        grads, parts, _, seg = worker.segment_gradient()
        assert seg.terminated[:, 0].any() and seg.truncated[:, 1:].any()
        if segment_number == 1 and policy == "lstm":
            assert seg.state.abs().sum() > 0 and not seg.starts[0].all()
        want = torch.autograd.grad(written_loss(worker.local, seg, config), worker.params)
        for got, expected in zip(grads, want, strict=True):
            torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
        assert math.isfinite(parts["policy_loss"]) and parts["entropy"] > 0


def test_sampling_draws_from_the_policy():
    import gymnasium as gym

    from madrl_fast.algos.a3c import ActorCritic

    features = torch.zeros(100_000, 8)
    generator = torch.Generator().manual_seed(0)
    net = ActorCritic(gym.spaces.Box(0, 1, (3,)), gym.spaces.Discrete(4), 1, hidden=(8,))
    logits = torch.tensor([0.0, 1.0, 2.0, -1.0])
    with torch.no_grad():
        net.head.logits.bias.copy_(logits)
    counts = torch.bincount(net.sample(features, generator), minlength=4)
    torch.testing.assert_close(counts / len(features), logits.softmax(0), atol=5e-3, rtol=0)
    net = ActorCritic(gym.spaces.Box(0, 1, (3,)), gym.spaces.Box(-1, 1, (2,)), 1, hidden=(8,))
    with torch.no_grad():
        net.head.mean.bias.copy_(torch.tensor([0.5, -1.0]))
        net.head.log_std.copy_(torch.tensor([0.0, -1.0]))
    actions = net.sample(features, generator)
    torch.testing.assert_close(actions.mean(0), torch.tensor([0.5, -1.0]), atol=1e-2, rtol=0)
    torch.testing.assert_close(actions.std(0), torch.tensor([1.0, math.exp(-1)]), atol=1e-2, rtol=0)


def test_rmsprop_rule():
    p = torch.nn.Parameter(torch.tensor([1.0, -2.0]))
    opt = SharedRMSProp([p], alpha=0.9, eps=0.1)
    g = torch.tensor([0.5, -1.0])
    opt.step([g], lr=0.01)
    s = 0.1 * g * g
    torch.testing.assert_close(opt.square_avg[0], s)
    torch.testing.assert_close(p.data, torch.tensor([1.0, -2.0]) - 0.01 * g / (s.sqrt() + 0.1))


# ------------------------------------------------------------------------------------------------
# asynchronous learning on the probe tasks


def probe_run(tmp_path, capsys, policy: str, options: dict, **kw: Any) -> dict[str, Any]:
    settings: dict[str, Any] = dict(
        env="probe",
        env_options=options,
        policy=policy,
        workers=2,
        num_envs=32,
        n_steps=4,
        hidden=(32,),
        gamma=0.5,  # the probe's reward is for the step's action: the later ones are noise
        lr=3e-3,
        entropy_coef=0.1,  # 0.01-0.05 let the discrete probe settle on a wrong action for a cue
        iteration_agent_steps=2048,
        iterations=40,
        eval_episodes=32,
        eval_deterministic=True,
        log_every=10**6,
        progress=False,
        run_dir=str(tmp_path / "run"),
    )
    settings.update(kw)
    return quiet(configs(**settings), capsys)


# The memory probe: its 4-step episodes are the segments, so the LSTM's gradient reaches the
# first step's cue.
MEMORY = dict(entropy_coef=0.05, iterations=20)


def probe_optimum(options: dict) -> int:
    """2 agents x 4 steps, reward 1 per correct step: 8 (memory: the 3 later steps, 6)."""
    return 2 * (3 if options.get("memory") else 4)


@pytest.mark.parametrize(
    "policy, options, settings",
    [("mlp", {}, {}), ("mlp", {"continuous": True}, {}), ("lstm", {"memory": True}, MEMORY)],
)
def test_one_worker_reaches_the_probe_optimum(probe, tmp_path, capsys, policy, options, settings):
    # One worker: the updates land in a fixed order, so the run is the same on every machine
    # and under any load (the learning is checked here; asynchrony in the next test).
    optimum = probe_optimum(options)
    result = probe_run(tmp_path, capsys, policy, options, workers=1, **settings)
    ret, random_ret = result["eval"]["mean_return"], result["eval"]["random"]["mean_return"]
    assert ret >= 0.9 * optimum, (ret, random_ret)
    assert random_ret < 0.6 * optimum
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    assert all(r["staleness"] == 0 for r in rows)  # nobody else updates in between
    assert rows[-1]["total_updates"] == sum(r["updates"] for r in rows)


def test_asynchronous_workers_reach_the_probe_optimum(probe, tmp_path, capsys):
    # Two worker processes on the discrete probe: the order of their updates depends on the
    # scheduler, and so does the result.  Most runs end at the optimum (8.0 in 6 runs here);
    # one .ci/run ended at 6.9, one of the 6 (cue, agent) pairs mapped wrong, which costs
    # 8/6 = 1.33 +- 0.17 of the return over 32 episodes.  0.7 of the optimum (5.6) lets such a
    # run pass by 6 standard errors and fails two wrong pairs (5.3) and random play (2.7).
    optimum = probe_optimum({})
    result = probe_run(tmp_path, capsys, "mlp", {}, workers=2)
    ret, random_ret = result["eval"]["mean_return"], result["eval"]["random"]["mean_return"]
    assert ret >= 0.7 * optimum, (ret, random_ret)
    assert random_ret < 0.6 * optimum
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    # Both workers learned.  Over the run, not per iteration: under load one worker can take
    # a whole iteration's quota before the other is scheduled.
    per_worker = np.array([[int(s) for s in str(r["worker_agent_steps"]).split("/")] for r in rows])
    assert per_worker.shape == (len(rows), 2) and per_worker.sum(axis=0).min() > 0
    assert rows[-1]["total_updates"] == sum(r["updates"] for r in rows)
    assert max(r["staleness"] for r in rows) > 0  # the workers' updates did overlap


def test_memory_probe_defeats_the_feed_forward_policy(probe, tmp_path, capsys):
    # The control of the LSTM case: without memory the later steps are guesses (1/3 right).
    result = probe_run(tmp_path, capsys, "mlp", {"memory": True}, workers=1, **MEMORY)
    assert result["eval"]["mean_return"] < 0.6 * probe_optimum({"memory": True})


# ------------------------------------------------------------------------------------------------
# checkpoints, resume, interruptions, failures


def test_resume_restores_parameters_optimiser_state_and_counters(tmp_path, capsys, monkeypatch):
    run_dir = tmp_path / "run"
    quiet(tiny(run_dir, iterations=2), capsys)
    saved = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    state = saved["learner"]
    assert state["updates"] > 0 and state["agent_steps"] >= 2 * 96
    assert all(s.abs().sum() > 0 for s in state["optimizer"]["square_avg"])  # worth restoring

    seen: dict[str, Any] = {}
    collect = A3CSource.collect

    def first_collect(self, steps):
        if not seen:  # the learner as the resumed run starts its first iteration
            learner = self.learner
            seen["net"] = {k: v.clone() for k, v in learner.net.state_dict().items()}
            seen["square_avg"] = [s.clone() for s in learner.optimizer.square_avg]
            seen["counters"] = (learner.updates, learner.agent_steps, learner.lr)
            seen["session"] = self.session
            seen["worker_steps"] = list(self.worker_agent_steps)
        return collect(self, steps)

    monkeypatch.setattr(A3CSource, "collect", first_collect)
    resumed = quiet((RunConfig(resume=str(run_dir), iterations=3), None), capsys)
    assert resumed["iteration"] == 3
    for key, value in state["net"].items():
        assert torch.equal(seen["net"][key], value), key
    for got, want in zip(seen["square_avg"], state["optimizer"]["square_avg"], strict=True):
        assert torch.equal(got, want)
    config = A3CConfig(**json.loads((run_dir / "config.json").read_text())["learner"])
    lr = config.lr * config.lr_decay ** (state["agent_steps"] / config.lr_decay_steps)
    assert seen["counters"] == (state["updates"], state["agent_steps"], pytest.approx(lr))
    assert seen["session"] == 1  # fresh seeded resets, not the first session's episodes
    assert seen["worker_steps"] == saved["source"]["worker_agent_steps"]
    rows = read_metrics(run_dir / "metrics.csv")
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    assert rows[2]["total_updates"] == state["updates"] + rows[2]["updates"]
    assert rows[2]["lr"] == pytest.approx(lr)


@pytest.mark.parametrize("parallel", ["processes", "threads"])
def test_a_kill_loses_at_most_the_iteration_in_flight(tmp_path, capsys, monkeypatch, parallel):
    # A second SIGINT abandons iteration 3: the checkpoint of iteration 2 stands, the workers
    # are gone, and a resume continues from it.
    update, calls = A3CLearner.update, []

    def signalling_update(self, batch):
        calls.append(1)
        if len(calls) == 3:
            signal.raise_signal(signal.SIGINT)
            signal.raise_signal(signal.SIGINT)
        return update(self, batch)

    monkeypatch.setattr(A3CLearner, "update", signalling_update)
    result = train.train(*tiny(tmp_path / "run", iterations=50, parallel=parallel))
    capsys.readouterr()
    assert result["stop_reason"] == "interrupted" and result["iteration"] == 2
    assert no_workers_left()
    checkpoint = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert checkpoint["runner"]["iteration"] == 2
    monkeypatch.undo()
    resumed = quiet((RunConfig(resume=str(tmp_path / "run"), iterations=4), None), capsys)
    assert resumed["iteration"] == 4 and no_workers_left()


class FailingEnv(ProbeEnv):
    """Raises on its seventh step."""

    def step(self, actions):
        self.steps = getattr(self, "steps", 0) + 1
        if self.steps == 7:
            raise RuntimeError("env exploded")
        return super().step(actions)


@pytest.mark.parametrize("parallel", ["processes", "threads"])
def test_a_worker_error_surfaces_in_collect_and_stops_every_worker(parallel):
    env = ProbeEnv(num_envs=2, seed=0)
    config = A3CConfig(parallel=parallel, workers=2, hidden=(8,), n_steps=2)
    learner = A3CLearner(config, EnvSpec.of(env), seed=0)

    def make_env(num_envs: int, seed: int) -> ProbeEnv:  # worker 1's env fails
        cls = FailingEnv if seed == seed_for(0, WORKER_SEED_KEY, 1) else ProbeEnv
        return cls(num_envs=num_envs, seed=seed)

    source = learner.make_source(SourceContext(env, make_env, 0, 1))
    with pytest.raises(RuntimeError, match="(?s)worker 1 failed.*env exploded"):
        source.collect(10**9)  # worker 0 would take hours without the stop
    runners = list(source._runners)
    source.close()
    assert env._closed and not any(r.is_alive() for r in runners)


def test_an_lstm_run_loads_as_a_policy_and_evaluates(tmp_path, capsys):
    import madrl_fast as mf
    from madrl_fast.runner.evaluate_cli import main as evaluate_main

    run_dir = tmp_path / "run"
    quiet(tiny(run_dir, policy="lstm", iterations=2), capsys)
    policy = mf.load_policy(run_dir)
    with policy.make_env(num_envs=2) as env:
        obs, _ = env.reset(seed=0)
        for _ in range(7):  # past an episode end: the hidden state restarts there
            obs, _, terminated, truncated, _ = env.step(policy.act(obs))
            policy.reset(terminated | truncated)
    evaluate_main([str(run_dir), "--episodes", "3", "--json", str(tmp_path / "eval.json")])
    capsys.readouterr()
    assert json.loads((tmp_path / "eval.json").read_text())["episodes"] == 3


# ------------------------------------------------------------------------------------------------
# the command line and the checks


def test_cli_options_and_help():
    run, config = train.parse_args(
        ["--algo", "a3c", "--workers", "3", "--policy", "lstm", "--hidden", "64", "--lr", "5e-5"]
    )
    assert run.algo == "a3c" and config == A3CConfig(
        workers=3, policy="lstm", hidden=(64,), lr=5e-5
    )
    help_text = " ".join(train.build_parser().format_help().split())
    assert "a3c options (with --algo a3c):" in help_text
    assert "not bit-for-bit reproducible" in help_text
    with pytest.raises(ValueError, match="A3CConfig.workers"):
        A3CConfig(workers=0)
    assert A3CConfig().entropy_weight(discrete=True) == 0.01
    assert A3CConfig().entropy_weight(discrete=False) == 1e-4
    assert A3CConfig(entropy_coef=0.0).entropy_weight(discrete=True) == 0.0


def test_image_observations_are_refused_before_the_run_directory_exists(tmp_path):
    options = dict(TINY_PURSUIT, obs_range=5, obs_layout="image_xy")
    with pytest.raises(ValueError, match="vector observations"):
        train.train(*tiny(tmp_path / "run", env_options=options))
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------------------------------------
# Pursuit


def test_a_short_pursuit_run_improves_the_return(tmp_path, capsys):
    # 8x8 map, 3 pursuers, 8 evaders caught by 2 pursuers on their cell, 50-step episodes.
    options = dict(
        x_size=8, y_size=8, n_pursuers=3, n_evaders=8, max_cycles=50, obs_range=5,
        surround=False, n_catch=2,
    )  # fmt: skip
    run, config = configs(
        env_options=options,
        num_envs=16,
        workers=1,  # one worker, deterministic: the return rises the same way on every run
        iteration_agent_steps=4800,  # about two episodes of every env (16 x 3 x 50 = 2400)
        iterations=20,
        seed=1,
        eval_episodes=32,
        log_every=10**6,
        progress=False,
        run_dir=str(tmp_path / "run"),
    )
    result = quiet((run, config), capsys)
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    # Against the first iteration's return (the untrained policy): the return often rises
    # within the second and third iterations already.
    first = rows[0]["global_return"]
    last = np.mean([r["global_return"] for r in rows[-3:]])
    assert last > first + 1.0, [round(r["global_return"], 2) for r in rows]
    assert result["eval"]["mean_return"] > result["eval"]["random"]["mean_return"] + 1.0
