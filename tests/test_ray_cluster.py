"""Ray workers on a simulated two-node cluster (``ray.cluster_utils.Cluster``, one CPU a
node): the workers spread over both nodes and the batches are still the local source's."""

from __future__ import annotations

import numpy as np
import pytest
import ray
import torch
from ray.cluster_utils import Cluster

from madrl_fast.algos.base import EnvSpec, learner_class
from madrl_fast.algos.trpo import TRPOConfig
from madrl_fast.nets import flat_params
from madrl_fast.runner import RunConfig
from madrl_fast.sources.local import LocalSource
from madrl_fast.sources.ray_workers import RaySource

TINY_ENV = dict(x_size=6, y_size=6, n_pursuers=2, n_evaders=2, max_cycles=5, obs_range=3)


@pytest.fixture(scope="module")
def two_nodes():
    # No dashboards: less to start (a raylet must register within Ray's fixed 30 s).
    cluster = Cluster(
        initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False}
    )
    cluster.add_node(num_cpus=1, include_dashboard=False)
    ray.init(address=cluster.address, log_to_driver=False)
    cluster.wait_for_nodes()
    yield cluster
    ray.shutdown()
    cluster.shutdown()


def _no_nan(row: dict) -> dict:
    return {k: None if v != v else v for k, v in row.items()}  # NaN: no episode ended


def _learner(run: RunConfig, env) -> object:
    torch.manual_seed(run.seed)
    return learner_class("trpo")(
        TRPOConfig(batch_size=4 * 2 * 4, hidden=(16,)), EnvSpec.of(env), run.seed
    )


def test_workers_on_two_nodes_give_the_local_batches(two_nodes):
    run = RunConfig(env_options=dict(TINY_ENV), num_envs=4, seed=7, backend="ray")
    local_env, ray_env = run.make_env(4, run.seed), run.make_env(4, run.seed)
    local_learner = _learner(run, local_env)
    rng = torch.get_rng_state()
    local = LocalSource(local_env, run.seed, reset_every=2)
    local.bind(local_learner.actor("stochastic"))
    expected = []
    for _ in range(3):  # across a seeded reset (reset_every 2) and episode ends
        batch = local.collect(6)
        expected.append((batch.buffer.obs.copy(), batch.buffer.actions.copy(), batch.episodes))
        local_learner.update(batch)
    local.close()
    assert sum(episodes["episodes"] for _, _, episodes in expected) > 0

    ray_learner = _learner(run, ray_env)
    torch.set_rng_state(rng)
    source = RaySource(run, ray_env, 2, num_workers=2)
    try:
        source.bind(ray_learner.actor("stochastic"))
        nodes = ray.get([w.node_id.remote() for w in source.workers])
        assert len(set(nodes)) == 2  # one worker per node (SPREAD)
        for obs, actions, episodes in expected:
            batch = source.collect(6)
            assert np.array_equal(batch.buffer.obs, obs)
            assert np.array_equal(batch.buffer.actions, actions)
            assert _no_nan(batch.episodes) == _no_nan(episodes)
            ray_learner.update(batch)
        assert torch.equal(flat_params(local_learner.policy), flat_params(ray_learner.policy))
    finally:
        source.close()
