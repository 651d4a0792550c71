"""Property tests over random Pursuit configurations (hypothesis): invariants that must hold for
any valid configuration and action sequence."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import madrl_fast as mf

configs = st.fixed_dictionaries(
    {
        "preset": st.sampled_from(["paper", "pettingzoo"]),
        "x_size": st.integers(3, 12),
        "y_size": st.integers(3, 12),
        "n_pursuers": st.integers(1, 6),
        "n_evaders": st.integers(1, 6),
        "obs_range": st.sampled_from([1, 3, 5, 7]),
        "surround": st.booleans(),
        "map_kind": st.sampled_from(["rectangle", "complex"]),
        "obs_layout": st.sampled_from(["vector", "image_xy", "image_yx"]),
        "include_id": st.booleans(),
        "max_cycles": st.integers(1, 30),
        "local_ratio": st.sampled_from([0.0, 0.5, 1.0]),
    }
)


def counts_from_obs(obs: np.ndarray, cfg) -> np.ndarray:
    """Pursuer-count channel of each row as (..., R, R) indexed [x, y], in agent units."""
    r = cfg.obs_range
    if cfg.obs_layout == "vector":
        ch = obs[..., : 3 * r * r].reshape(*obs.shape[:-1], 3, r, r)[..., 1, :, :]
    elif cfg.obs_layout == "image_xy":
        ch = obs[..., 1]
    else:
        ch = np.swapaxes(obs[..., 1], -1, -2)
    return np.rint(ch * cfg.layer_norm)


@settings(max_examples=40, deadline=None)
@given(options=configs, seed=st.integers(0, 2**32 - 1))
def test_invariants_hold_for_any_configuration(options: dict, seed: int) -> None:
    try:
        env = mf.make("pursuit", num_envs=2, seed=seed, n_catch=1, **options)
    except ValueError as exc:  # too small a map for the agents: must say so
        assert "free cells" in str(exc)
        return
    with env:
        cfg = env.config
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        h = cfg.obs_range // 2
        for _ in range(40):
            obs, rew, term, trunc, info = env.step(rng.integers(0, 5, (2, cfg.n_pursuers)))
            assert np.isfinite(rew).all() and obs.dtype == np.float32
            for e in range(2):
                s = env.get_state(e)
                free = s.obstacles == 0
                assert free[s.pursuer_xy[:, 0], s.pursuer_xy[:, 1]].all()
                alive = s.evader_xy[s.evader_alive]
                assert free[alive[:, 0], alive[:, 1]].all()
                assert s.step < cfg.max_cycles
                # Each pursuer sees itself: its own cell's count is at least 1.
                own = counts_from_obs(obs[e], cfg)[:, h, h]
                assert (own >= 1).all()
                for row in obs[e]:
                    assert env.single_observation_space.contains(row)
                if cfg.local_ratio == 0.0:
                    assert np.allclose(rew[e], rew[e, 0])
            assert (info["episode"]["length"][info["_episode"]] <= cfg.max_cycles).all()
