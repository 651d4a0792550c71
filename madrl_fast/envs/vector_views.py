"""Single-agent vector views: every agent of every env is one slot of a batch.

A learner written for single-agent vector envs (Stable-Baselines3, CleanRL-style Gymnasium code)
trains one shared policy on all agents through these views, as PettingZoo's SuperSuit route
(``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1``) gives, but straight over the
kernel's buffers: a step is one native call plus a few whole-batch numpy operations, with no
Python loop over envs or agents.

Slots: ``num_envs x num_agents`` of them, slot ``e * num_agents + i`` is agent ``i`` of env
``e`` (the kernels' row order, so observations, rewards and actions are reshapes).  The
observation and action spaces of a slot are the task's per-agent spaces.

Episode ends: an env's episode ends for all of its slots at once (terminated or truncated as
the env reports it; the ``pettingzoo`` presets report Gymnasium truncation at ``max_cycles``
here, whatever the PettingZoo adapter reports).  An agent that is done on its own while its
env goes on (a fallen Multi-Walker walker with ``terminate_on_fall=False``) keeps its slot
until the env's episode ends, observing what the env gives it (zeros once removed): SuperSuit's
``black_death`` convention.  Autoreset is same-step: the observation returned for an ended
slot is already its next episode's first.

* :class:`GymnasiumVectorView` is a ``gymnasium.vector.VectorEnv`` with
  ``metadata["autoreset_mode"] = AutoresetMode.SAME_STEP``: when slots end, ``info`` holds
  ``final_obs`` (an array over all slots, valid where ``info["_final_obs"]``) and an empty
  ``final_info``, as Gymnasium's same-step ``SyncVectorEnv`` does; the keys are absent on steps
  where nothing ends.  Episode statistics come from Gymnasium's own
  ``gymnasium.wrappers.vector.RecordEpisodeStatistics`` (the env's ``info["episode"]`` per env
  is ``view.vec_env``'s).
* ``madrl_fast.envs.sb3_view.SB3VecEnv`` is Stable-Baselines3's ``VecEnv`` (its module
  imports SB3 and therefore torch).

Returned arrays are copies (``copy=False`` gives views of the env's buffers, valid until the
next call, for code that copies what it keeps).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from madrl_fast.envs.base import VecEnv


class SlotLayout:
    """How a vec env's ``(num_envs, num_agents, ...)`` arrays map onto slots."""

    def __init__(self, vec_env: VecEnv) -> None:
        if getattr(getattr(vec_env, "config", None), "external_evaders", False):
            raise ValueError("a vector view cannot drive external_evaders (no evader actions)")
        self.vec_env = vec_env
        self.n_envs, self.n_agents = vec_env.num_envs, vec_env.num_agents
        self.n_slots = self.n_envs * self.n_agents
        self.obs_shape = (self.n_slots, *vec_env.single_observation_space.shape)
        self.action_shape = (self.n_envs, self.n_agents, *vec_env.single_action_space.shape)

    def obs(self, obs: np.ndarray, copy: bool) -> np.ndarray:
        flat = obs.reshape(self.obs_shape)
        return flat.copy() if copy else flat

    def actions(self, actions: Any) -> np.ndarray:
        actions = np.asarray(actions)
        try:  # reshape checks the size itself (one call less on the hot path)
            return actions.reshape(self.action_shape)
        except ValueError:
            raise ValueError(
                f"actions must hold one action per slot: shape "
                f"{(self.n_slots, *self.action_shape[2:])}, got {actions.shape}"
            ) from None

    def per_slot(self, per_env: np.ndarray) -> np.ndarray:
        """A per-env array repeated for each agent of the env."""
        return per_env.repeat(self.n_agents)


class GymnasiumVectorView(gym.vector.VectorEnv):
    """A ``gymnasium.vector.VectorEnv`` whose sub-environments are the agents of ``vec_env``
    (see the module docstring); ``num_envs`` is the number of slots."""

    def __init__(self, vec_env: VecEnv, copy: bool = True, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.layout = SlotLayout(vec_env)
        self.vec_env = vec_env
        self.copy = copy
        self.num_envs = self.layout.n_slots
        self.single_observation_space = vec_env.single_observation_space
        self.single_action_space = vec_env.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = render_mode
        self.metadata = {
            "autoreset_mode": AutoresetMode.SAME_STEP,
            "render_modes": ["rgb_array"],
            "render_fps": vec_env.metadata.get("render_fps", 30),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Resets every env (env ``e`` re-seeded from ``(seed, e)`` when given a seed)."""
        obs, _ = self.vec_env.reset(seed=seed, options=options)
        return self.layout.obs(obs, self.copy), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        layout = self.layout
        obs, rewards, terminated, truncated, info = self.vec_env.step(layout.actions(actions))
        infos: dict[str, Any] = {}
        ended = info["_final_obs"]
        if np.count_nonzero(ended):
            mask = layout.per_slot(ended)
            final = info["final_obs"].reshape(layout.obs_shape)
            infos["final_obs"] = final.copy() if self.copy else final
            infos["_final_obs"] = mask
            infos["final_info"] = {}
            infos["_final_info"] = mask
        rewards = rewards.reshape(-1)
        return (
            layout.obs(obs, self.copy),
            rewards.copy() if self.copy else rewards,
            layout.per_slot(terminated),
            layout.per_slot(truncated),
            infos,
        )

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One frame per env (not per slot) in ``rgb_array`` mode."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        return tuple(self.vec_env.render(e) for e in range(self.vec_env.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        self.vec_env.close()
