"""Rollout workers on Ray (``madrl_fast.sources.ray_workers``) on a local Ray instance of 2 CPUs,
started once for the module: bit-identity with the local source through a checkpoint and
resume, a GRU policy's carry split over workers, a killed worker replaced (directly and inside a
run that learns), the CLI flags, and the errors.  Ray's startup dominates the file's time."""

from __future__ import annotations

import os
import signal
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import ray
import torch

import madrl_fast as mf
from madrl_fast import train
from madrl_fast.algos.base import EnvSpec, learner_class
from madrl_fast.algos.trpo import TRPOConfig
from madrl_fast.nets import flat_params
from madrl_fast.runner import RunConfig
from madrl_fast.runner.metrics import read_metrics
from madrl_fast.seeding import TRAIN_SEED_KEY, seed_for
from madrl_fast.sources import ray_workers
from madrl_fast.sources.local import LocalSource
from madrl_fast.sources.ray_workers import RaySource
from madrl_fast.train import parse_args
from tests.train_helpers import configs

TINY_ENV = dict(x_size=6, y_size=6, n_pursuers=2, n_evaders=2, max_cycles=5, obs_range=3)
TINY_WATERWORLD = dict(n_pursuers=2, n_evaders=2, n_poison=2, n_coop=1, n_sensors=4, max_cycles=5)
LEARNING_ENV = dict(
    x_size=8, y_size=8, n_pursuers=3, n_evaders=8, max_cycles=50, obs_range=5,
    surround=False, n_catch=2,
)  # fmt: skip
# Columns that differ between the backends by nature: clocks and the Ray source's own.
NOT_COMPARED = {"wall_time_s", "agent_steps_per_s", "sample_agent_steps_per_s"}
NOT_COMPARED |= set(RaySource.metric_fields)

# Every Ray test shares one xdist worker (tests/test_ray_cluster.py: why).
pytestmark = pytest.mark.xdist_group("ray")


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """One local Ray instance of 2 CPUs for the module (sources join it: ray_workers.connect)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _rows(run_dir: Path) -> list[dict[str, Any]]:
    rows = read_metrics(run_dir / "metrics.csv")
    return [{k: None if v != v else v for k, v in r.items() if k not in NOT_COMPARED} for r in rows]


def _quiet(config: tuple[RunConfig, Any], capsys) -> dict[str, Any]:
    result = train.train(*config)
    capsys.readouterr()
    return result


def test_first_env_plays_the_slice_of_a_larger_env():
    for task, options in (("pursuit", TINY_ENV), ("waterworld", TINY_WATERWORLD)):
        whole = mf.make(task, num_envs=4, **options)
        part = mf.make(task, num_envs=2, first_env=2, **options)
        obs_whole = whole.reset(seed=5)[0].copy()
        assert np.array_equal(obs_whole[2:], part.reset(seed=5)[0])
        assert not np.array_equal(obs_whole[:2], part.reset(seed=5)[0])
        whole.close()
        part.close()


def test_ray_run_is_the_local_run_bit_for_bit_through_a_resume(tmp_path, capsys):
    # 2 workers x 2 envs against one local env of 4; 5-step episodes end inside the batches,
    # and the resume after iteration 2 replays the workers' envs mid reset period.
    common = dict(
        env_options=dict(TINY_ENV), num_envs=4, batch_size=4 * 2 * 4, hidden=(16,), seed=3,
        env_reset_every=3, eval_episodes=2, progress=False, log_every=1000,
    )  # fmt: skip
    _quiet(configs(run_dir=str(tmp_path / "local"), iterations=4, **common), capsys)
    ray_run = dict(backend="ray", num_workers=2, **common)
    _quiet(configs(run_dir=str(tmp_path / "ray"), iterations=2, **ray_run), capsys)
    resumed = _quiet((RunConfig(resume=str(tmp_path / "ray"), iterations=4), None), capsys)
    assert resumed["iteration"] == 4

    local_rows, ray_rows = _rows(tmp_path / "local"), _rows(tmp_path / "ray")
    assert sum(r["episodes"] for r in local_rows) > 0
    assert ray_rows == local_rows
    local, remote = train.load_run(tmp_path / "local"), train.load_run(tmp_path / "ray")
    assert torch.equal(flat_params(local["policy"]), flat_params(remote["policy"]))
    assert torch.equal(local["checkpoint"]["torch_rng"], remote["checkpoint"]["torch_rng"])
    metrics = read_metrics(tmp_path / "ray" / "metrics.csv")
    assert all(r["worker_restarts"] == 0 and r["ray_bytes_in"] > 0 for r in metrics)


@pytest.mark.parametrize(
    "algo, env, options, settings",
    [
        ("dqn", "pursuit", TINY_ENV, dict(hidden=(16,))),
        ("ddpg", "waterworld", TINY_WATERWORLD, dict(hidden=(16,), noise="ou")),
    ],
)
def test_off_policy_learners_on_ray_are_their_local_runs(
    algo, env, options, settings, tmp_path, capsys
):
    # Replay stays in the learner; the OU noise (DDPG's actor carry) travels with the workers.
    config = learner_class(algo).config_class(
        collect_steps=6, learning_starts=10, batch_size=8, **settings
    )
    common = dict(
        algo=algo, env=env, env_options=dict(options), num_envs=4, iterations=4, seed=2,
        eval_episodes=2, progress="off",
    )  # fmt: skip
    for backend in ("local", "ray"):
        run = RunConfig(run_dir=str(tmp_path / backend), backend=backend, num_workers=2, **common)
        _quiet((run, config), capsys)
    off = {"env_steps_per_s", "gradient_steps_per_s"}
    strip = [
        [{k: v for k, v in r.items() if k not in off} for r in _rows(tmp_path / b)]
        for b in ("local", "ray")
    ]
    assert strip[0] == strip[1] and any(r["gradient_steps"] for r in strip[0])
    local, remote = train.load_run(tmp_path / "local"), train.load_run(tmp_path / "ray")
    assert torch.equal(flat_params(local["policy"]), flat_params(remote["policy"]))


def _trpo(run: RunConfig, env: Any, **config: Any) -> Any:
    torch.manual_seed(run.seed)
    return learner_class("trpo")(TRPOConfig(**config), EnvSpec.of(env), run.seed)


def test_gru_carry_over_workers_and_a_killed_worker_reseeded(capsys):
    # Box actions and a recurrent policy: each worker keeps its rows of the carry.
    run = RunConfig(
        env="waterworld", env_options=dict(TINY_WATERWORLD), num_envs=4, seed=1,
        backend="ray", num_workers=2,
    )  # fmt: skip
    learner_config = dict(batch_size=4 * 2 * 6, hidden=(8,), policy="gru")
    local_env, ray_env = run.make_env(4, run.seed), run.make_env(4, run.seed)
    local_learner, ray_learner = _trpo(run, local_env, **learner_config), None
    local = LocalSource(local_env, run.seed, reset_every=10)
    local.bind(local_learner.actor("stochastic"))
    torch_state = torch.get_rng_state()
    steps = local_learner.steps_per_iteration(4)
    local_batches = []
    for _ in range(2):
        batch = local.collect(steps)
        local_batches.append((batch.buffer.obs.copy(), batch.buffer.actions.copy(), batch.carry))
        local_learner.update(batch)
    local.close()

    ray_learner = _trpo(run, ray_env, **learner_config)
    torch.set_rng_state(torch_state)
    source = RaySource(run, ray_env, 10, 2)
    try:
        source.bind(ray_learner.actor("stochastic"))
        for i in range(2):
            batch = source.collect(steps)
            obs, actions, carry = local_batches[i]
            assert np.array_equal(batch.buffer.obs, obs)
            assert np.array_equal(batch.buffer.actions, actions)
            if i:  # the carry at the batch's start: rows of both workers side by side
                assert all(torch.equal(carry[k], batch.carry[k]) for k in carry)
            ray_learner.update(batch)
        assert torch.equal(flat_params(local_learner.policy), flat_params(ray_learner.policy))

        pids = source.worker_pids()
        os.kill(pids[1], signal.SIGKILL)  # a worker dies between iterations
        batch = source.collect(steps)
        assert "worker 1 failed" in capsys.readouterr().out
        assert batch.source_metrics["worker_restarts"] == 1
        assert source.worker_pids()[0] == pids[0] and source.worker_pids()[1] != pids[1]
        # Its envs (global 2 and 3) restarted from the run's seed and the batch number.
        fresh = mf.make("waterworld", num_envs=2, first_env=2, **TINY_WATERWORLD)
        expected = fresh.reset(seed=seed_for(run.seed, TRAIN_SEED_KEY, 2))[0]
        assert np.array_equal(batch.buffer.obs[0, 2:], expected)
        assert np.isfinite(batch.buffer.rewards).all()
        # The restarted worker's state replays from that reset.
        state = source.state_dict()
        assert int(state["workers"][1]["reset_batch"]) == 2
        assert int(state["workers"][0]["reset_batch"]) == 0
    finally:
        source.close()


def test_killed_worker_is_replaced_and_a_pursuit_run_learns(tmp_path, capsys, monkeypatch):
    # 16 envs over 2 workers with their own draws; a worker killed before iteration 3.
    collect, killed = RaySource.collect, []

    def collect_killing_once(self: RaySource, steps: int) -> Any:
        if self.batches == 2 and not killed:
            killed.append(self.worker_pids()[0])
            os.kill(killed[0], signal.SIGKILL)
        return collect(self, steps)

    monkeypatch.setattr(RaySource, "collect", collect_killing_once)
    run, learner = configs(
        env_options=dict(LEARNING_ENV), num_envs=16, batch_size=2400, iterations=20, seed=0,
        eval_episodes=16, log_every=1000, progress=False, run_dir=str(tmp_path / "run"),
        backend="ray", num_workers=2, ray_sampling="independent",
    )  # fmt: skip
    result = _quiet((run, learner), capsys)
    assert result["stop_reason"] == "iterations" and result["iteration"] == 20
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    assert [r["worker_restarts"] for r in rows] == [0, 0, 1] + [0] * 17
    first = np.mean([r["global_return"] for r in rows[:3]])
    last = np.mean([r["global_return"] for r in rows[-3:]])
    assert last > first + 1.0, [round(r["global_return"], 2) for r in rows]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_cluster_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(ray, "is_initialized", lambda: False)  # as in a fresh process
    address = f"127.0.0.1:{_free_port()}"
    with pytest.raises(ConnectionError, match=rf"no Ray cluster answers at '{address}'"):
        ray_workers.connect(address)
    with pytest.raises(ValueError, match="HOST:PORT"):
        ray_workers.connect("headnode")


def test_cli_flags_and_the_documented_gaps(tmp_path):
    argv = ["--backend", "ray", "--num-workers", "4", "--ray-address", "auto", "--num-envs", "8"]
    run, _ = parse_args(argv + ["--ray-sampling", "independent"])
    assert (run.backend, run.num_workers, run.ray_address) == ("ray", 4, "auto")
    assert run.ray_sampling == "independent"
    with pytest.raises(ValueError, match="multiple of num_workers"):
        RunConfig(backend="ray", num_workers=3, num_envs=16)
    with pytest.raises(ValueError, match="curriculum .* does not run on Ray"):
        RunConfig(env="multiwalker", backend="ray", curriculum="n_walkers=2:3")
    with pytest.raises(ValueError, match="a3c brings its own sample source"):
        train.prepare(RunConfig(algo="a3c", backend="ray", run_dir=str(tmp_path / "a3c")))
    assert not (tmp_path / "a3c").exists()
