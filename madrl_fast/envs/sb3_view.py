"""A Stable-Baselines3 ``VecEnv`` whose sub-environments are the agents of a madrl_fast vec env.

``madrl_fast.sb3_vec_env("pursuit", num_envs=8)`` builds one; slots, episode ends and the
``black_death`` convention are those of :mod:`madrl_fast.envs.vector_views`.  How they map onto
SB3's conventions:

* ``step_wait`` returns ``(obs, rewards, dones, infos)`` over all ``num_envs x num_agents``
  slots; ``dones`` is terminated or truncated, and the observation of a done slot is already its
  next episode's first (SB3's autoreset);
* ``infos`` is a list with one dict per slot, empty except where the slot's episode ended: there
  it holds ``"terminal_observation"`` (the episode's last observation, a copy),
  ``"TimeLimit.truncated"`` (True when the episode was truncated, not terminated, so SB3
  bootstraps from the terminal observation) and ``"episode"`` (``{"r": return, "l": length,
  "t": seconds since the view was made}``, the statistics SB3's ``Monitor`` would add, so
  ``ep_rew_mean`` is logged without a ``VecMonitor``; one wrapped around it replaces them with
  the same values);
* ``seed(s)`` (what ``model.learn`` calls) takes effect at the next ``reset()``, which re-seeds
  env ``e`` from ``(s, e)``; ``reset_infos`` are empty dicts;
* ``get_attr`` / ``set_attr`` / ``env_method`` reach the one vec env behind every slot (a value
  is the same for all of them), ``env_is_wrapped`` is False for every slot; ``get_images``
  gives one frame per env, not per slot.

This module imports Stable-Baselines3, and with it torch.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv as SB3BaseVecEnv

from madrl_fast.envs.base import VecEnv
from madrl_fast.envs.vector_views import SlotLayout


class SB3VecEnv(SB3BaseVecEnv):
    """Stable-Baselines3's ``VecEnv`` over every agent of ``vec_env`` (see the module doc)."""

    def __init__(self, vec_env: VecEnv, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.layout = SlotLayout(vec_env)
        self.vec_env = vec_env
        self._render_mode = render_mode  # read by get_attr("render_mode") in the base __init__
        self._pending: Any = None
        self._start = time.time()
        super().__init__(
            self.layout.n_slots, vec_env.single_observation_space, vec_env.single_action_space
        )

    def reset(self) -> np.ndarray:
        seed = self._seeds[0]
        obs, _ = self.vec_env.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self.layout.obs(obs, copy=True)

    def step_async(self, actions: np.ndarray) -> None:
        self._pending = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        layout = self.layout
        actions, self._pending = self._pending, None
        obs, rewards, terminated, truncated, info = self.vec_env.step(layout.actions(actions))
        ended = info["_final_obs"]
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if np.count_nonzero(ended):  # cheaper than ended.any() on a small array
            final, episode = info["final_obs"], info["episode"]
            seconds = round(time.time() - self._start, 6)
            a = layout.n_agents
            for e in np.flatnonzero(ended):  # only the envs whose episode ended
                timeout = bool(truncated[e] and not terminated[e])
                length = int(episode["length"][e])
                returns = episode["return"][e].tolist()
                for i in range(a):
                    infos[e * a + i] = {
                        "terminal_observation": final[e, i].copy(),
                        "TimeLimit.truncated": timeout,
                        "episode": {"r": returns[i], "l": length, "t": seconds},
                    }
        return (
            layout.obs(obs, copy=True),
            rewards.flatten(),  # a copy
            layout.per_slot(ended),
            infos,
        )

    def close(self) -> None:
        self.vec_env.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self.vec_env.render(e) for e in range(self.vec_env.num_envs)]

    # -- attributes: one vec env behind every slot -----------------------------------------------
    def _count(self, indices: Any) -> int:
        return len(list(self._get_indices(indices)))

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        if attr_name == "render_mode":
            value = self._render_mode
        else:
            value = getattr(self.vec_env, attr_name)
        return [value] * self._count(indices)

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.vec_env, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        result = getattr(self.vec_env, method_name)(*method_args, **method_kwargs)
        return [result] * self._count(indices)

    def env_is_wrapped(self, wrapper_class: type, indices: Iterable[int] | None = None) -> list:
        return [False] * self._count(indices)
