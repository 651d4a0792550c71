"""On-policy rollout storage and advantage estimation for the parameter-sharing learners.

Parameter sharing makes agents extra batch rows: every array is laid out
``(T, num_envs, n_agents, ...)`` and a learner flattens the first three axes into
``T * num_envs * n_agents`` agent-steps (spec 5.2: PS batches are counted in agent-steps).

Episode boundaries follow the env contract (DESIGN section 4): autoreset is same-step, so when
env ``e``'s episode ends at step ``t`` (``terminated[t, e]`` or ``truncated[t, e]``) the buffer's
``obs[t + 1, e]`` is already the *next* episode's first observation and the episode's last
observation is kept in ``final_obs[t, e]``.

Typical use (spec 5.4)::

    buf = RolloutBuffer.for_env(env, T=128)
    obs, _ = env.reset(seed=0)
    start = np.zeros(env.num_envs, np.int64)
    obs = collect(env, policy_fn, buf, obs)
    t_idx = episode_time_index(buf.terminated, buf.truncated, start)
    rows = flat(buf.obs), flat(t_idx, buf.n_agents)  # (N, *obs_shape), (N,)
    buf.values[:] = baseline.predict(*rows).reshape(buf.values.shape)
    next_v = bootstrap_values(buf, baseline.predict, t_idx)
    adv, _ = gae(buf.rewards, buf.values, next_v, buf.terminated, buf.truncated, gamma, lam)
    adv = standardize(adv)
    ret = discounted_returns(buf.rewards, buf.terminated, buf.truncated, gamma)
    baseline.fit(*rows, flat(ret))  # after the advantages: predicted before refitting
    start = next_time_offset(t_idx, buf.terminated, buf.truncated)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from madrl_fast import timing

# policy_fn(obs[E, A, *obs_shape]) -> (actions[E, A, *action_shape], log_probs[E, A])
PolicyFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
# predict(obs[N, *obs_shape], t[N]) -> values[N]
PredictFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _copy_into(dst: np.ndarray, src: Any, name: str) -> None:
    """Copies ``src`` into ``dst`` after an exact shape check (no silent broadcasting)."""
    if np.shape(src) != dst.shape:
        raise ValueError(f"{name} must have shape {dst.shape}, got {np.shape(src)}")
    np.copyto(dst, src, casting="unsafe")


def _per_env(mask: np.ndarray, ndim: int) -> np.ndarray:
    """A ``(T, E)`` mask with trailing unit axes so that it broadcasts against ``ndim`` axes."""
    return mask.reshape(mask.shape + (1,) * (ndim - mask.ndim))


class RolloutBuffer:
    """Preallocated storage for ``T`` steps of ``num_envs`` vectorised envs with ``n_agents`` each.

    Arrays (all owned by the buffer, written in place):

    ============== =============================== =====================================
    name           shape                           contents
    ============== =============================== =====================================
    ``obs``        (T, E, A, *obs_shape) float32   observation the action was taken in
    ``actions``    (T, E, A, *action_shape)        action taken (``action_dtype``)
    ``log_probs``  (T, E, A) float32               log pi_old(a | o) of that action
    ``rewards``    (T, E, A) float32               reward received for it
    ``values``     (T, E, A) float32               V(obs); filled by the learner, not ``add``
    ``terminated`` (T, E) bool                     episode ended in a terminal state
    ``truncated``  (T, E) bool                     episode cut (``max_cycles``)
    ``final_mask`` (T, E) bool                     env's ``info["_final_obs"]``
    ``final_obs``  (T, E, A, *obs_shape) float32   last obs of the episode where
                                                   ``final_mask``, zeros elsewhere
    ``last_obs``   (E, A, *obs_shape) float32      obs after the buffer (set by ``collect``)
    ============== =============================== =====================================
    """

    def __init__(
        self,
        T: int,
        num_envs: int,
        n_agents: int,
        obs_shape: tuple[int, ...],
        action_shape: tuple[int, ...] = (),
        action_dtype: Any = np.int64,
    ) -> None:
        for name, value in (("T", T), ("num_envs", num_envs), ("n_agents", n_agents)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        self.T, self.num_envs, self.n_agents = int(T), int(num_envs), int(n_agents)
        self.obs_shape = tuple(int(d) for d in obs_shape)
        self.action_shape = tuple(int(d) for d in action_shape)
        rows = (self.T, self.num_envs, self.n_agents)
        self.obs = np.zeros(rows + self.obs_shape, np.float32)
        self.actions = np.zeros(rows + self.action_shape, action_dtype)
        self.log_probs = np.zeros(rows, np.float32)
        self.rewards = np.zeros(rows, np.float32)
        self.values = np.zeros(rows, np.float32)
        self.terminated = np.zeros(rows[:2], bool)
        self.truncated = np.zeros(rows[:2], bool)
        self.final_mask = np.zeros(rows[:2], bool)
        self.final_obs = np.zeros_like(self.obs)
        self.last_obs = np.zeros(rows[1:] + self.obs_shape, np.float32)

    @classmethod
    def for_env(cls, env: Any, T: int) -> RolloutBuffer:
        """A buffer shaped for ``env``: int64 actions for a Discrete space, float32 for a Box."""
        space = env.single_action_space
        if isinstance(space, gym.spaces.Discrete):
            action_shape, action_dtype = (), np.int64
        elif isinstance(space, gym.spaces.Box):
            action_shape, action_dtype = space.shape, np.float32
        else:
            raise TypeError(f"unsupported action space {space!r}")
        obs_shape = env.single_observation_space.shape
        return cls(T, env.num_envs, env.num_agents, obs_shape, action_shape, action_dtype)

    def add(
        self,
        t: int,
        obs: np.ndarray,
        actions: np.ndarray,
        log_probs: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        final_obs: np.ndarray,
        final_mask: np.ndarray,
    ) -> None:
        """Copies one step into row ``t``; the inputs may be views the env later overwrites.

        Args:
            t: row in ``[0, T)``.
            obs: (E, A, *obs_shape) observation the actions were chosen in.
            actions: (E, A, *action_shape).
            log_probs: (E, A).
            rewards: (E, A) from ``env.step``.
            terminated, truncated: (E,) bool from ``env.step``.
            final_obs: (E, A, *obs_shape) ``info["final_obs"]``; only rows under ``final_mask``
                are read.
            final_mask: (E,) bool ``info["_final_obs"]``.
        """
        _copy_into(self.obs[t], obs, "obs")
        self._add_outcome(
            t, actions, log_probs, rewards, terminated, truncated, final_obs, final_mask
        )

    def _add_outcome(
        self,
        t: int,
        actions: np.ndarray,
        log_probs: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        final_obs: np.ndarray,
        final_mask: np.ndarray,
    ) -> None:
        """Everything ``add`` stores except ``obs`` (which ``collect`` copies before stepping)."""
        _copy_into(self.actions[t], actions, "actions")
        _copy_into(self.log_probs[t], log_probs, "log_probs")
        _copy_into(self.rewards[t], rewards, "rewards")
        _copy_into(self.terminated[t], terminated, "terminated")
        _copy_into(self.truncated[t], truncated, "truncated")
        _copy_into(self.final_mask[t], final_mask, "final_mask")
        if np.shape(final_obs) != self.final_obs.shape[1:]:
            raise ValueError(
                f"final_obs must have shape {self.final_obs.shape[1:]}, got {np.shape(final_obs)}"
            )
        mask = self.final_mask[t]  # (E,)
        row = self.final_obs[t]  # (E, A, *obs_shape)
        row.fill(0.0)  # rows of envs that did not end hold no stale data from an earlier rollout
        if mask.any():
            row[mask] = np.asarray(final_obs)[mask]  # fancy indexing copies

    @property
    def dones(self) -> np.ndarray:
        """(T, E) bool: an episode ended at this step (terminated or truncated)."""
        return self.terminated | self.truncated


def agent_steps(buffer: RolloutBuffer) -> int:
    """Agent-steps in the buffer, ``T * num_envs * n_agents`` (REF counts PS batches so)."""
    return buffer.T * buffer.num_envs * buffer.n_agents


def collect(
    env: Any,
    policy_fn: PolicyFn,
    buffer: RolloutBuffer,
    obs: np.ndarray,
    on_step: Callable[[int, dict[str, Any]], None] | None = None,
) -> np.ndarray:
    """Fills all ``T`` rows of ``buffer`` by stepping the vectorised ``env`` from ``obs``.

    Args:
        env: a VecEnv (``env.step(actions) -> obs, rewards, terminated, truncated, info``).
        policy_fn: ``policy_fn(obs[E, A, *obs_shape]) -> (actions, log_probs[E, A])`` as numpy.
            It receives the buffer's own copy of the observation, which stays valid.
        buffer: storage to overwrite; ``buffer.values`` is left untouched.
        obs: (E, A, *obs_shape) observation to start from (from ``reset`` or the previous call).
        on_step: optional ``on_step(t, info)`` called after each env step, e.g. to log
            ``info["episode"]`` or reset recurrent state under ``info["_episode"]``; ``info``
            holds views valid only during the call.

    Returns:
        (E, A, *obs_shape) the observation after the last step, to continue from; a view of the
        env's buffer (valid until the next env call), also copied into ``buffer.last_obs``.
    """
    section = timing.section  # the breakdown's timer (madrl_fast.timing): free while off
    for t in range(buffer.T):
        obs_t = buffer.obs[t]  # (E, A, *obs_shape)
        with section("sample/buffer_writes"):
            _copy_into(obs_t, obs, "obs")  # before env.step overwrites the env's buffer in place
        actions, log_probs = policy_fn(obs_t)
        with section("sample/env_step"):
            obs, rewards, terminated, truncated, info = env.step(actions)
        with section("sample/buffer_writes"):
            buffer._add_outcome(
                t,
                actions,
                log_probs,
                rewards,
                terminated,
                truncated,
                info["final_obs"],
                info["_final_obs"],
            )
        if on_step is not None:
            with section("sample/episode_hooks"):
                on_step(t, info)
    _copy_into(buffer.last_obs, obs, "obs")
    return obs


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    gamma: float,
    lam: float,
    bootstrap_truncation: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation over a buffer with same-step autoreset.

    ``delta_t = r_t + gamma * V_next_t * (1 - terminated_t) - V(s_t)`` and
    ``A_t = delta_t + gamma * lam * A_{t+1}``, the recursion restarting after every episode end
    (terminated or truncated), where ``V_next_t`` is

    * ``values[t + 1]`` when no episode ended at ``t`` and ``t < T - 1``;
    * ``next_values[t]`` at the last row ``t = T - 1`` when no episode ended there (the episode
      runs on past the buffer);
    * ``next_values[t]`` where the episode was truncated at ``t`` if ``bootstrap_truncation``,
      else 0 (REF: "no bootstrap at time-outs", spec 5.4);
    * 0 where the episode terminated at ``t`` (termination wins over truncation).

    Args:
        rewards: (T, E, A) rewards.
        values: (T, E, A) ``V(obs[t])``.
        next_values: (T, E, A). Where an episode ended at ``t``: ``V(final_obs[t])`` (read only
            for truncations with ``bootstrap_truncation``); at ``t = T - 1`` with no end: ``V`` of
            the observation after the buffer (``buffer.last_obs``); elsewhere unused, and may
            hold anything, NaN included. ``bootstrap_values`` builds it.
        terminated, truncated: (T, E) bool.
        gamma: discount.
        lam: GAE lambda.
        bootstrap_truncation: bootstrap from ``V(final_obs)`` at truncations.

    Returns:
        ``(advantages, returns)``, both (T, E, A), ``returns = advantages + values`` (the
        TD(lambda) value targets).
    """
    rewards, values, next_values = np.asarray(rewards), np.asarray(values), np.asarray(next_values)
    dtype = np.result_type(rewards, values, next_values, np.float32)
    if not rewards.shape == values.shape == next_values.shape:
        raise ValueError(
            f"rewards, values, next_values must share a shape, got {rewards.shape}, "
            f"{values.shape}, {next_values.shape}"
        )
    term = _per_env(np.asarray(terminated, bool), rewards.ndim)  # (T, E, 1)
    trunc = _per_env(np.asarray(truncated, bool), rewards.ndim)
    ended = term | trunc
    # Episode ends at which next_values is read: truncations, if they bootstrap.
    use_next = trunc & ~term if bootstrap_truncation else np.zeros_like(ended)
    T = rewards.shape[0]
    advantages = np.zeros(rewards.shape, dtype)
    running = np.zeros(rewards.shape[1:], dtype)  # A_{t+1} within the current episode
    for t in range(T - 1, -1, -1):
        follow = values[t + 1] if t < T - 1 else next_values[t]  # V(s_{t+1}) without an end
        at_end = np.where(use_next[t], next_values[t], 0.0)
        v_next = np.where(ended[t], at_end, follow)
        delta = rewards[t] + gamma * v_next - values[t]
        running = delta + gamma * lam * np.where(ended[t], 0.0, running)
        advantages[t] = running
    return advantages, advantages + values


def discounted_returns(
    rewards: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    gamma: float,
    tail_values: np.ndarray | None = None,
) -> np.ndarray:
    """Discounted reward-to-go ``G_t = r_t + gamma * G_{t+1}``, restarting at episode ends.

    This is REF's regression target for the linear baseline (spec 5.4/5.5): nothing is
    bootstrapped at terminations or truncations.  An episode still running at the last row adds
    ``gamma * tail_values`` there when given (e.g. ``V(buffer.last_obs)``), else nothing.

    Args:
        rewards: (T, E, A).
        terminated, truncated: (T, E) bool.
        gamma: discount.
        tail_values: optional (E, A) value of the observation after the buffer.

    Returns:
        (T, E, A) returns, float32 or wider like ``rewards``.
    """
    rewards = np.asarray(rewards)
    ended = _per_env(np.asarray(terminated, bool) | np.asarray(truncated, bool), rewards.ndim)
    returns = np.zeros(rewards.shape, np.result_type(rewards, np.float32))
    running = np.zeros(rewards.shape[1:], returns.dtype)
    if tail_values is not None:
        _copy_into(running, tail_values, "tail_values")
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = rewards[t] + gamma * np.where(ended[t], 0.0, running)
        returns[t] = running
    return returns


def standardize(x: np.ndarray, eps: float = 1e-8) -> np.ndarray:
    """``(x - mean) / (std + eps)`` over all elements (population std, as REF)."""
    x = np.asarray(x)
    return (x - x.mean()) / (x.std() + eps)


def episode_time_index(
    terminated: np.ndarray, truncated: np.ndarray, start: np.ndarray | None = None
) -> np.ndarray:
    """Time step within the current episode of each buffer row's observation.

    Args:
        terminated, truncated: (T, E) bool.
        start: optional (E,) index of row 0's observation within its episode (its episode may
            have begun in an earlier buffer; see ``next_time_offset``); zeros by default.

    Returns:
        (T, E) int64: 0 on the first row of each episode (the row after an end), counting up.
    """
    ended = np.asarray(terminated, bool) | np.asarray(truncated, bool)  # (T, E)
    T, E = ended.shape
    start = np.zeros(E, np.int64) if start is None else np.asarray(start, np.int64)
    if start.shape != (E,):
        raise ValueError(f"start must have shape {(E,)}, got {start.shape}")
    steps = np.arange(T, dtype=np.int64)[:, None]  # (T, 1)
    begins = np.zeros((T, E), bool)  # row t starts an episode inside the buffer
    begins[1:] = ended[:-1]
    first = np.maximum.accumulate(np.where(begins, steps, 0), axis=0)  # latest start row <= t
    in_first_episode = np.cumsum(begins, axis=0) == 0  # row still in row 0's episode
    return steps - first + np.where(in_first_episode, start, 0)


def next_time_offset(
    time_index: np.ndarray, terminated: np.ndarray, truncated: np.ndarray
) -> np.ndarray:
    """(E,) time index of the observation after the buffer: ``start`` for the next buffer."""
    ended_last = np.asarray(terminated, bool)[-1] | np.asarray(truncated, bool)[-1]
    return np.where(ended_last, 0, np.asarray(time_index)[-1] + 1).astype(np.int64)


def bootstrap_values(
    buffer: RolloutBuffer,
    predict: PredictFn,
    time_index: np.ndarray,
    bootstrap_truncation: bool = True,
) -> np.ndarray:
    """``next_values`` for ``gae``, evaluating ``predict`` once on just the rows it needs.

    Truncated (and not terminated) rows get ``V(final_obs[t])`` at time ``time_index[t] + 1``
    (skipped without ``bootstrap_truncation``, as ``gae`` then ignores them); the last row,
    where no episode ended, gets ``V(last_obs)`` at ``time_index[T - 1] + 1``; every other
    entry is 0 (unused by ``gae``).

    Args:
        buffer: a filled buffer (``collect`` sets ``last_obs``).
        predict: ``predict(obs[N, *obs_shape], t[N]) -> values[N]``, e.g. a baseline's.
        time_index: (T, E) from ``episode_time_index``.
        bootstrap_truncation: also evaluate the final observations of truncated episodes.

    Returns:
        (T, E, A) float32.
    """
    A = buffer.n_agents
    next_values = np.zeros(buffer.rewards.shape, np.float32)  # (T, E, A)
    cut = buffer.truncated & ~buffer.terminated  # (T, E)
    if not bootstrap_truncation:
        cut[:] = False
    running = ~buffer.dones[-1]  # (E,) episodes that continue past the buffer
    obs = np.concatenate(
        [buffer.final_obs[cut], buffer.last_obs[running]]
    )  # (n_cut + n_running, A, *obs_shape)
    t_next = np.concatenate([time_index[cut], time_index[-1][running]]) + 1  # (n,)
    if len(obs) == 0:
        return next_values
    v = np.asarray(predict(obs.reshape(-1, *buffer.obs_shape), np.repeat(t_next, A)))
    v = v.reshape(-1, A)  # (n, A)
    n_cut = int(cut.sum())
    next_values[cut] = v[:n_cut]
    next_values[-1][running] = v[n_cut:]
    return next_values


def flat(x: np.ndarray, n_agents: int | None = None) -> np.ndarray:
    """Merges the leading ``(T, E, A)`` axes into agent-step rows ``(T * E * A, ...)``.

    With ``n_agents``, ``x`` is per-env ``(T, E)`` (e.g. a time index) and is repeated over the
    agents first, so that it lines up with the rows of the per-agent arrays.
    """
    x = np.asarray(x)
    if n_agents is not None:
        x = np.repeat(x[:, :, None], n_agents, axis=2)
    return x.reshape(-1, *x.shape[3:])
