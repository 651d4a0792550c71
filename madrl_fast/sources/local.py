"""``LocalSource``: one vector env in this process, stepped by the bound actor.

Episodes are not cut at batch boundaries: every env runs its full ``max_cycles`` (REF's
horizon), so an episode usually spans several batches; each batch carries the episode time index
of its rows.  Every ``reset_every`` batches all envs are reset with a seed derived from ``(seed,
batch number)``; in between they only autoreset.  The env's random generator cannot be saved, so
``state_dict`` keeps the actions played since the last seeded reset and ``load_state_dict``
replays them: a restored source continues bit-for-bit like an uninterrupted one.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from madrl_fast.actors import TorchActor
from madrl_fast.rollout import RolloutBuffer, collect, episode_time_index, next_time_offset
from madrl_fast.seeding import TRAIN_SEED_KEY, seed_for
from madrl_fast.sources.batch import Batch, EpisodeStats


def _action_log_dtype(space: gym.Space) -> np.dtype:
    if isinstance(space, gym.spaces.Discrete):
        return np.dtype(np.uint8 if space.n <= 256 else np.int32)
    return np.dtype(np.float32)  # exactly the float32 the env was given


def _env_actions(log: np.ndarray, space: gym.Space) -> np.ndarray:
    return log.astype(np.int32) if isinstance(space, gym.spaces.Discrete) else log


class _StepHook:
    """``collect``'s ``on_step``: episode statistics, and episode starts for the actor."""

    def __init__(self, actor: TorchActor) -> None:
        self.actor = actor
        self.stats = EpisodeStats()

    def __call__(self, t: int, info: dict[str, Any]) -> None:
        self.stats(t, info)
        self.actor.reset(info["_episode"])


class LocalSource:
    """Collects from ``env`` (owned: ``close`` closes it) with seeded resets every
    ``reset_every`` batches, starting from ``seed``."""

    def __init__(self, env: Any, seed: int, reset_every: int) -> None:
        if isinstance(reset_every, bool) or not isinstance(reset_every, int) or reset_every < 1:
            raise ValueError(f"reset_every must be a positive integer, got {reset_every!r}")
        self.env = env
        self.seed = seed
        self.reset_every = reset_every
        self.num_envs, self.n_agents = env.num_envs, env.num_agents
        self.action_space = env.single_action_space
        self.actor: TorchActor | None = None
        self.batches = 0  # batches collected so far
        self._buffer: RolloutBuffer | None = None
        self._obs: np.ndarray | None = None
        self._action_log: list[np.ndarray] = []  # actions since the last seeded reset
        self._time_offset = np.zeros(self.num_envs, np.int64)

    def bind(self, actor: TorchActor) -> None:
        self.actor = actor

    def _reset_seed(self, batch: int) -> int:
        return seed_for(self.seed, TRAIN_SEED_KEY, batch)

    def collect(self, steps: int) -> Batch:
        if self.actor is None:
            raise RuntimeError("LocalSource.collect: bind an actor first")
        t_start = time.perf_counter()
        actor = self.actor
        if self.batches % self.reset_every == 0:
            self._obs, _ = self.env.reset(seed=self._reset_seed(self.batches))
            self._action_log, self._time_offset = [], np.zeros(self.num_envs, np.int64)
            actor.reset(None)
        if self._buffer is None or self._buffer.T != steps:
            self._buffer = RolloutBuffer.for_env(self.env, steps)
        buffer = self._buffer

        carry = None
        if actor.recurrent:
            if actor.state is None:
                actor.reset_carry(self.num_envs, self.n_agents)
            carry = actor.carry_state()  # what the actor starts this buffer from
        hook = _StepHook(actor)
        self._obs = collect(self.env, actor.act, buffer, self._obs, on_step=hook)
        sample_s = time.perf_counter() - t_start
        self._action_log.append(buffer.actions.astype(_action_log_dtype(self.action_space)))
        t_index = episode_time_index(buffer.terminated, buffer.truncated, self._time_offset)
        self._time_offset = next_time_offset(t_index, buffer.terminated, buffer.truncated)
        self.batches += 1
        stats = hook.stats
        row, returns = stats.row(), stats.global_returns
        return Batch(buffer, t_index, carry, row, sample_s, returns, episode_stats=stats)

    def state_dict(self) -> dict[str, Any]:
        # The batch number of the seeded reset the replay starts from; on a multiple of
        # reset_every the next batch resets anyway and there is nothing to replay.
        phase = self.batches % self.reset_every
        replay = self._action_log if phase else []
        log = np.concatenate(replay) if replay else np.zeros((0,), np.uint8)
        return {
            "batches": self.batches,
            "reset_batch": self.batches - phase,
            "action_log": torch.from_numpy(log),
            "time_offset": torch.from_numpy(self._time_offset.copy()),
            "actor_carry": None if self.actor is None else self.actor.carry_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores the counters and the actor's carry, and replays the env to where it was."""
        if self.actor is None:
            raise RuntimeError("LocalSource.load_state_dict: bind an actor first")
        self.batches = int(state["batches"])
        self._time_offset = state["time_offset"].numpy().astype(np.int64)
        self.actor.load_carry_state(state["actor_carry"])
        self._action_log, self._obs = [], None
        if self.batches % self.reset_every:  # else the next batch starts with a seeded reset
            logged = state["action_log"].numpy()
            seed = self._reset_seed(int(state["reset_batch"]))
            self._obs = self._replay(seed, _env_actions(logged, self.action_space))
            self._action_log = [logged]

    def _replay(self, seed: int, actions: np.ndarray) -> np.ndarray:
        """Seeded reset, then ``actions[t]`` step by step: the env's state and RNG as they were."""
        obs, _ = self.env.reset(seed=seed)
        for step_actions in actions:
            obs = self.env.step(step_actions)[0]
        return obs

    def close(self) -> None:
        self.env.close()
