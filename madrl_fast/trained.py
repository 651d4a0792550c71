"""A trained policy, loaded from a run directory: ``mf.load_policy(RUN_DIR)``.

::

    import madrl_fast as mf
    policy = mf.load_policy("runs/pursuit-seed0-...")     # the last checkpoint
    env = policy.make_env(num_envs=4)                     # the run's task, preset and options
    obs, _ = env.reset(seed=0)
    actions = policy.act(obs)                             # obs[E, A, ...] -> actions[E, A, ...]
    obs, rewards, terminated, truncated, info = env.step(actions)
    policy.reset(terminated | truncated)                  # recurrent policies: episode starts

``act`` is batched over envs (a single env's ``obs[A, ...]`` works too), plays the policy's mode
(``deterministic=True``) or samples it, and keeps a recurrent policy's hidden state per env
between calls; call ``reset(mask)`` where episodes ended (``reset()`` for all).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from madrl_fast.runner.loop import load_run


class TrainedPolicy:
    """The policy of a run directory's checkpoint, as a numpy batch policy."""

    def __init__(self, run_dir: str | Path, deterministic: bool | None = None) -> None:
        loaded = load_run(run_dir)
        self.run_dir = Path(run_dir)
        self.run = loaded["run"]
        self.learner_config = loaded["learner_config"]
        self.learner = loaded["learner"]
        self.iteration = loaded["checkpoint"]["runner"]["iteration"]
        if deterministic is None:
            deterministic = self.run.eval_deterministic
        self.deterministic = bool(deterministic)
        self._actor = self.learner.actor("deterministic" if deterministic else "stochastic")
        self._obs_shape = tuple(self.learner.spec.observation_space.shape)

    @property
    def env_id(self) -> str:
        return self.run.env

    def make_env(self, num_envs: int = 1, seed: int = 0) -> Any:
        """A vector env of the run's task, preset and options (training reward mix)."""
        return self.run.make_env(num_envs, seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions for ``obs[E, A, *obs_shape]`` (or one env's ``obs[A, *obs_shape]``)."""
        obs = np.asarray(obs, np.float32)
        row = (self.learner.spec.n_agents, *self._obs_shape)  # one env's observations
        single = obs.ndim == len(row)
        if obs.ndim not in (len(row), len(row) + 1) or obs.shape[-len(row) :] != row:
            raise ValueError(f"obs must have shape (num_envs, *{row}) or {row}, got {obs.shape}")
        actions = self._actor(obs[None] if single else obs)
        return actions[0] if single else actions

    __call__ = act

    def reset(self, mask: np.ndarray | None = None) -> None:
        """The envs under ``mask`` (all for None) start an episode at their next ``act``."""
        self._actor.reset(mask)


def load_policy(run_dir: str | Path, deterministic: bool | None = None) -> TrainedPolicy:
    """The trained policy of ``run_dir``; ``deterministic`` defaults to the run's evaluation
    setting (``--eval-deterministic``)."""
    return TrainedPolicy(run_dir, deterministic)
