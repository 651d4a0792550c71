"""``RaySource``: the run's envs spread over Ray actors (rollout workers), on one machine or many.

Worker ``k`` of ``N`` holds one vector env of ``E = num_envs / N`` envs built with
``first_env = k·E``: its envs are the run's global envs ``k·E … (k+1)·E − 1`` and draw from the
same ``(seed, env)`` streams as in one local env of ``N·E`` envs; each worker drives its env
with a :class:`~madrl_fast.sources.local.LocalSource` (the same seeded resets every
``reset_every`` batches, episode time index and checkpoint replay).  Each iteration the driver
puts the policy's weights, the actor's float settings (DQN's epsilon) and torch's generator
state in the object store once; every worker collects its ``T`` steps and returns its rollout
(numpy arrays; ``final_obs`` only where episodes ended), its episode statistics and its carry.
The driver writes the blocks side by side into one ``RolloutBuffer`` of ``N·E`` envs and
orders the episodes by (step, global env), as one vector env reports them.

Action sampling (``sampling``):

``exact``
    Every worker plays the actor on a batch as wide as the whole run (its own envs' rows in
    their place, zeros elsewhere), from the driver's torch generator state: the network sees
    the batch shape the local source gives it, so its float rounding is the same, and every
    worker draws the same random numbers as the single local actor would, keeping its own
    rows'.  The run is then bit-for-bit the local run of ``N·E`` envs (the driver's generator
    is set to where the workers' ended, as the local actor would leave it).  The price: each
    worker's policy inference and random draws cover ``N·E`` envs, not ``E``.
``independent``
    Each worker plays only its own ``E`` envs, with torch's generator seeded from ``(seed,
    RAY_SAMPLING_KEY, iteration, worker)``: the same process in distribution, inference cost
    ``E`` per worker (the choice for many workers), not bit-identical to the local source.

Faults: a worker whose task fails (its process killed, its node lost, an env error) is
killed and started again; its envs are reseeded from ``seed_for(seed, TRAIN_SEED_KEY,
iteration)`` (its carry and time offsets start over) and it collects the iteration again from
the same object; the other workers' blocks stand.  The ``worker_restarts`` column counts the
restarts of each iteration, and a line on stdout names the worker and the error.  After
``max_restarts`` failures in one iteration the error is raised.
"""

from __future__ import annotations

import os
import socket
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from madrl_fast.rollout import RolloutBuffer
from madrl_fast.seeding import RAY_SAMPLING_KEY, seed_for
from madrl_fast.sources.batch import Batch, EpisodeStats
from madrl_fast.sources.local import LocalSource

SAMPLING_MODES = ("exact", "independent")
# The buffer arrays that travel back, laid out (T, E, ...); final_obs travels as its rows.
_STEP_ARRAYS = (
    "obs",
    "actions",
    "log_probs",
    "rewards",
    "terminated",
    "truncated",
    "final_mask",
)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as e:  # pragma: no cover - the extra not installed
        raise ImportError('backend "ray" needs Ray: pip install -e ".[ray]" (Ray 2.x)') from e
    return ray


def connect(address: str | None, num_cpus: int | None = None) -> bool:
    """Connects this process to Ray; True when it started (and so owns) the Ray instance.

    ``address`` None starts a local instance with ``num_cpus`` (default: this machine's);
    ``"auto"`` joins the cluster that ``ray start`` runs on this machine, ``host:port`` the
    one whose head listens there.  An unreachable cluster raises ``ConnectionError`` naming
    the address.  Already connected (a caller's ``ray.init``): nothing to do.
    """
    ray = _import_ray()
    if ray.is_initialized():
        return False
    if address is None:
        cpus = num_cpus if num_cpus is not None else os.cpu_count()
        ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=True)
        return True
    if address != "auto":
        _check_reachable(address)
    try:
        ray.init(address=address, log_to_driver=True)
    except ConnectionError as e:
        raise ConnectionError(
            f"RunConfig.ray_address: no Ray cluster at {address!r} ({e}); start one with "
            "`ray start --head` (and `ray start --address=HEAD:6379` on the other machines)"
        ) from e
    return False


def _check_reachable(address: str, timeout_s: float = 3.0) -> None:
    """A TCP connection to the head's GCS port, so that a wrong address fails in seconds."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(
            f"RunConfig.ray_address: expected 'auto' or HOST:PORT (the head's GCS port, 6379 "
            f"by default), got {address!r}"
        )
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as e:
        raise ConnectionError(
            f"RunConfig.ray_address: no Ray cluster answers at {address!r} ({e}); start its "
            "head with `ray start --head` there, or leave --ray-address out for a local Ray "
            "instance"
        ) from e


def _action_log_dtype(space: gym.Space) -> np.dtype:
    """The dtype ``LocalSource`` logs actions in (an empty log must concatenate with it)."""
    if isinstance(space, gym.spaces.Discrete):
        return np.dtype(np.uint8 if space.n <= 256 else np.int32)
    return np.dtype(np.float32)


class _WideActor:
    """The bound actor played on a batch ``width`` envs wide whose rows ``offset …
    offset + E`` are this worker's (``exact`` sampling); the other rows hold zeros, and the
    actor's carry and masks are as wide.  Only this worker's rows come out."""

    def __init__(self, inner: Any, width: int, offset: int, num_envs: int) -> None:
        self.inner, self.width = inner, width
        self.rows = slice(offset, offset + num_envs)
        self.recurrent = inner.recurrent
        self._obs: np.ndarray | None = None

    @property
    def state(self) -> Any:
        return self.inner.state

    def act(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._obs is None or self._obs.shape[1:] != obs.shape[1:]:
            self._obs = np.zeros((self.width, *obs.shape[1:]), obs.dtype)
        self._obs[self.rows] = obs
        actions, log_probs = self.inner.act(self._obs)
        return actions[self.rows], log_probs[self.rows]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs)[0]

    def reset(self, mask: np.ndarray | None = None) -> None:
        if mask is None:
            self.inner.reset(None)
            return
        wide = np.zeros(self.width, bool)
        wide[self.rows] = mask
        self.inner.reset(wide)

    def reset_carry(self, num_envs: int, n_agents: int) -> None:
        self.inner.reset_carry(self.width, n_agents)

    def carry_state(self) -> dict[str, torch.Tensor] | None:
        carry = self.inner.carry_state()
        if carry is None:
            return None
        return {name: value[self.rows].clone() for name, value in carry.items()}

    def load_carry_state(self, carry: dict[str, torch.Tensor] | None) -> None:
        if carry is None:
            self.inner.load_carry_state(None)
            return
        wide = {}
        for name, value in carry.items():
            full = torch.zeros((self.width, *value.shape[1:]), dtype=value.dtype)
            full[self.rows] = value
            wide[name] = full
        self.inner.load_carry_state(wide)


class RolloutWorker:
    """One worker's envs and actor (the body of a Ray actor; plain Python, testable alone)."""

    def __init__(
        self,
        run: Any,
        index: int,
        num_workers: int,
        reset_every: int,
        sampling: str,
        actor: Any,
    ) -> None:
        if run.torch_threads:
            torch.set_num_threads(run.torch_threads)
        self.run, self.index, self.sampling = run, index, sampling
        envs = run.num_envs // num_workers
        self.env = run.make_env(envs, run.seed, first_env=index * envs)
        self.source = LocalSource(self.env, run.seed, reset_every)
        self.actor = actor
        if sampling == "exact":
            actor = _WideActor(actor, run.num_envs, index * envs, envs)
        self.source.bind(actor)
        self._reseeded_at: int | None = None  # the iteration of a restart's seeded reset

    def pid(self) -> int:
        return os.getpid()

    def node_id(self) -> str:
        """The Ray node this worker runs on."""
        import ray

        return ray.get_runtime_context().get_node_id()

    def reseed(self, iteration: int) -> None:
        """A restarted worker: envs reset from ``(seed, TRAIN_SEED_KEY, iteration)``, carry
        and episode time offsets from zero, the reset schedule continuing from ``iteration``."""
        env, space = self.env, self.env.single_action_space
        empty = (0, env.num_envs, env.num_agents, *space.shape)
        self.source.load_state_dict(
            {
                "batches": iteration,
                "reset_batch": iteration,
                "action_log": torch.from_numpy(np.zeros(empty, _action_log_dtype(space))),
                "time_offset": torch.zeros(env.num_envs, dtype=torch.int64),
                "actor_carry": None,
            }
        )
        if iteration % self.source.reset_every:  # else the next collect resets on schedule
            self._reseeded_at = iteration

    def collect(self, steps: int, payload: dict[str, Any]) -> dict[str, Any]:
        """``steps`` steps of this worker's envs with the driver's weights (``payload``)."""
        policy = self.actor.policy
        policy.load_state_dict(payload["weights"])
        for name, value in payload["settings"].items():
            setattr(self.actor, name, value)
        if self.sampling == "exact":
            torch.set_rng_state(payload["rng"])
        else:
            key = (RAY_SAMPLING_KEY, payload["iteration"], self.index)
            torch.manual_seed(seed_for(self.run.seed, *key))
        batch = self.source.collect(steps)
        buffer, stats = batch.buffer, batch.episode_stats
        out = {name: getattr(buffer, name) for name in _STEP_ARRAYS}
        out["final_rows"] = buffer.final_obs[buffer.final_mask]
        out["last_obs"] = buffer.last_obs
        return {
            "arrays": out,
            "time_index": batch.time_index,
            "carry": batch.carry,
            "episodes": {
                "global": stats.global_returns,
                "local": stats.local_returns,
                "return": stats.returns,
                "ends": stats.ends,
            },
            "sample_s": batch.sample_seconds,
            "rng": torch.get_rng_state() if self.sampling == "exact" else None,
        }

    def state_dict(self) -> dict[str, Any]:
        state = self.source.state_dict()
        reseeded = self._reseeded_at
        if reseeded is not None and reseeded > state["reset_batch"]:
            state["reset_batch"] = reseeded  # the replay starts from the restart's reset
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.source.load_state_dict(state)
        phase_start = state["batches"] - state["batches"] % self.source.reset_every
        reset_batch = int(state["reset_batch"])
        self._reseeded_at = reset_batch if reset_batch > phase_start else None

    def close(self) -> None:
        self.source.close()


class RaySource:
    """``SampleSource`` over ``num_workers`` Ray actors (module docstring).

    ``env`` is the run's env on the driver, kept for its spaces and closed by ``close``; the
    workers build their own from ``run`` (``run.make_env``), so ``run`` must be picklable and
    ``madrl_fast`` importable on every node.
    """

    metric_fields = ("worker_restarts", "ray_worker_sample_s", "ray_bytes_out", "ray_bytes_in")
    """Per iteration: workers restarted; the slowest worker's own collection time; bytes put
    in the object store (weights, settings, generator state: one object, fetched once per
    node); bytes of the rollouts returned."""

    def __init__(
        self,
        run: Any,
        env: Any,
        reset_every: int,
        num_workers: int,
        address: str | None = None,
        sampling: str = "exact",
        max_restarts: int = 3,
        num_cpus: int | None = None,
    ) -> None:
        if not (isinstance(num_workers, int) and num_workers >= 1):
            raise ValueError(f"num_workers must be a positive integer, got {num_workers!r}")
        if run.num_envs % num_workers:
            raise ValueError(
                f"RunConfig.num_envs ({run.num_envs}) must be a multiple of num_workers "
                f"({num_workers}): each worker steps num_envs / num_workers envs"
            )
        if sampling not in SAMPLING_MODES:
            raise ValueError(f"sampling must be one of {SAMPLING_MODES}, got {sampling!r}")
        self.ray = _import_ray()
        self.run, self.env, self.reset_every = run, env, reset_every
        self.num_workers, self.sampling, self.max_restarts = num_workers, sampling, max_restarts
        self.num_envs, self.n_agents = env.num_envs, env.num_agents
        self.envs_per_worker = run.num_envs // num_workers
        self.seed = run.seed
        self.batches = 0
        self.restarts = 0  # over the run (this session)
        self.actor: Any = None
        self.workers: list[Any] = []
        self._buffer: RolloutBuffer | None = None
        self._owns_ray = connect(address, num_cpus)
        self._remote_class = self.ray.remote(RolloutWorker).options(
            num_cpus=1, max_restarts=0, scheduling_strategy="SPREAD"
        )

    # -- workers ---------------------------------------------------------------------------------
    def _start(self, index: int) -> Any:
        return self._remote_class.remote(
            self.run, index, self.num_workers, self.reset_every, self.sampling, self._actor_ref
        )

    def bind(self, actor: Any) -> None:
        """Sends a copy of ``actor`` (its policy, mode and settings) to newly started workers;
        its weights and float settings follow every iteration."""
        if self.workers:
            raise RuntimeError("RaySource.bind: already bound (workers started)")
        self.actor = actor
        self._actor_ref = self.ray.put(actor)
        self.workers = [self._start(k) for k in range(self.num_workers)]
        self.ray.get([w.pid.remote() for w in self.workers])  # started, or the error now

    def worker_pids(self) -> list[int]:
        return self.ray.get([w.pid.remote() for w in self.workers])

    def _restart(self, index: int, error: BaseException) -> None:
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else ""
        print(
            f"ray: worker {index} failed in iteration {self.batches + 1} "
            f"({type(error).__name__}: {first_line[:200]}); restarting it, its envs reseeded "
            f"from (seed, batch {self.batches}) and the iteration collected again",
            flush=True,
        )
        try:
            self.ray.kill(self.workers[index], no_restart=True)
        except Exception:  # already gone
            pass
        worker = self._start(index)
        self.ray.get(worker.reseed.remote(self.batches))
        self.workers[index] = worker
        self.restarts += 1

    # -- the protocol ----------------------------------------------------------------------------
    def _payload(self) -> dict[str, Any]:
        policy = self.actor.policy
        weights = policy.state_dict()  # serialized by ray.put at once
        settings = {k: v for k, v in vars(self.actor).items() if type(v) is float}
        return {
            "weights": weights,
            "settings": settings,
            "rng": torch.get_rng_state() if self.sampling == "exact" else None,
            "iteration": self.batches,
        }

    def collect(self, steps: int) -> Batch:
        if not self.workers:
            raise RuntimeError("RaySource.collect: bind an actor first")
        ray = self.ray
        t_start = time.perf_counter()
        payload = self._payload()
        bytes_out = sum(t.nbytes for t in payload["weights"].values())
        bytes_out += 0 if payload["rng"] is None else payload["rng"].nbytes
        ref = ray.put(payload)
        pending = {self.workers[k].collect.remote(steps, ref): k for k in range(self.num_workers)}
        results: list[Any] = [None] * self.num_workers
        failures = 0
        while pending:
            (done,), _ = ray.wait(list(pending), num_returns=1)
            k = pending.pop(done)
            try:
                results[k] = ray.get(done)
            except (ray.exceptions.RayActorError, ray.exceptions.RayTaskError) as e:
                failures += 1
                if failures > self.max_restarts:
                    raise RuntimeError(
                        f"RaySource: {failures} worker failures in iteration "
                        f"{self.batches + 1}; giving up"
                    ) from e
                self._restart(k, e)
                pending[self.workers[k].collect.remote(steps, ref)] = k
        batch = self._merge(steps, results)
        if self.sampling == "exact":
            states = [r["rng"] for r in results]
            if any(not torch.equal(states[0], s) for s in states[1:]):
                raise RuntimeError("RaySource: the workers' generators diverged (exact sampling)")
            torch.set_rng_state(states[0])  # where the local actor would have left it
        self.batches += 1
        batch.sample_seconds = time.perf_counter() - t_start
        bytes_in = sum(a.nbytes for r in results for a in r["arrays"].values())
        bytes_in += sum(r["time_index"].nbytes for r in results)
        batch.source_metrics = {
            "worker_restarts": failures,
            "ray_worker_sample_s": max(r["sample_s"] for r in results),
            "ray_bytes_out": bytes_out,
            "ray_bytes_in": bytes_in,
        }
        return batch

    def _merge(self, steps: int, results: list[dict[str, Any]]) -> Batch:
        """The workers' blocks side by side: one batch of ``N·E`` envs."""
        E = self.envs_per_worker
        if self._buffer is None or self._buffer.T != steps:
            self._buffer = RolloutBuffer.for_env(self.env, steps)
        buffer = self._buffer
        buffer.final_obs.fill(0.0)
        time_index = np.empty((steps, self.num_envs), np.int64)
        stats = EpisodeStats()
        episodes = []
        for k, result in enumerate(results):
            block, arrays = slice(k * E, (k + 1) * E), result["arrays"]
            for name in _STEP_ARRAYS:
                getattr(buffer, name)[:, block] = arrays[name]
            buffer.final_obs[:, block][arrays["final_mask"]] = arrays["final_rows"]
            buffer.last_obs[block] = arrays["last_obs"]
            time_index[:, block] = result["time_index"]
            ep = result["episodes"]
            for (t, e), g, loc, ret in zip(
                ep["ends"], ep["global"], ep["local"], ep["return"], strict=True
            ):
                episodes.append((t, k * E + e, g, loc, ret))
        episodes.sort(key=lambda row: row[:2])  # as one vector env reports them
        for t, e, g, loc, ret in episodes:
            stats.ends.append((t, e))
            stats.global_returns.append(g)
            stats.local_returns.append(loc)
            stats.returns.append(ret)
        carries = [r["carry"] for r in results]
        carry = None
        if carries[0] is not None:
            carry = {name: torch.cat([c[name] for c in carries]) for name in carries[0]}
        return Batch(
            buffer,
            time_index,
            carry,
            stats.row(),
            0.0,
            stats.global_returns,
            episode_stats=stats,
        )

    def state_dict(self) -> dict[str, Any]:
        return {
            "batches": self.batches,
            "num_workers": self.num_workers,
            "workers": self.ray.get([w.state_dict.remote() for w in self.workers]),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if int(state["num_workers"]) != self.num_workers:
            raise ValueError(
                f"RaySource: the checkpoint has {state['num_workers']} workers' states, this "
                f"run {self.num_workers}"
            )
        self.batches = int(state["batches"])
        self.ray.get(
            [
                w.load_state_dict.remote(s)
                for w, s in zip(self.workers, state["workers"], strict=True)
            ]
        )

    def close(self) -> None:
        for worker in self.workers:
            try:
                self.ray.kill(worker, no_restart=True)
            except Exception:
                pass
        self.workers = []
        self.env.close()
        if self._owns_ray:
            self.ray.shutdown()
            self._owns_ray = False
