"""Ray workers on a simulated two-node cluster (``ray.cluster_utils.Cluster``, one CPU a
node): the workers spread over both nodes and the batches are still the local source's."""

from __future__ import annotations

import contextlib
import os
import signal
from pathlib import Path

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


# Every Ray test shares one xdist worker: a cluster's head writes its address where a plain
# ray.init() in another worker would find and join it.
pytestmark = pytest.mark.xdist_group("ray")

# A node's raylet waits a fixed 15 s for its dashboard agent (a Python process) to write its
# ports, and aborts if it has not (it did, while training runs shared the cores: the agent's
# imports took longer); Ray then reports "timed out during startup" after its own 30 s.  Such a
# start is retried, from scratch, up to NODE_TRIES times.
NODE_TRIES = 4
NODE_START_S = 300.0  # for all nodes to show up once started (Ray's default 30 s)


def _children() -> set[int]:
    """This process's child processes (Linux /proc): where a failed node's processes are."""
    me, found = os.getpid(), set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # ended meanwhile
            continue
        if int(fields[1]) == me:
            found.add(int(stat.parent.name))
    return found


def _add_node(cluster: Cluster) -> None:
    for attempt in range(1, NODE_TRIES + 1):
        before = _children()
        try:
            cluster.add_node(wait=False, num_cpus=1, include_dashboard=False)
            return
        except Exception as e:
            if "timed out during startup" not in str(e) or attempt == NODE_TRIES:
                raise
            for pid in _children() - before:  # the failed node's GCS, raylet, reaper, ...
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
                with contextlib.suppress(ChildProcessError):
                    os.waitpid(pid, 0)


@pytest.fixture(scope="module")
def two_nodes():
    # No dashboards: less to start.  The head is up before the second node is added.
    cluster = Cluster()
    try:
        for _ in range(2):
            _add_node(cluster)
            cluster.wait_for_nodes(timeout=NODE_START_S)
        ray.init(address=cluster.address, log_to_driver=False)
        yield cluster
    finally:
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
