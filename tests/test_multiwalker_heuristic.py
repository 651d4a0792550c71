"""The Multi-Walker gait controller: phase machine by hand (classic and Box2D 2.4 constants), and
statistically against random play and zero actions in both presets."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import madrl_fast as mf
from madrl_fast.heuristics import RandomPolicy, make_policy
from madrl_fast.heuristics.multiwalker import GAITS, GaitParams, MultiwalkerHeuristic


def push_off_obs() -> np.ndarray:
    """One walker: leg 0 touching the ground, the supporting hip (leg 1) below 0.1."""
    obs = np.zeros((1, 1, 31), np.float32)
    obs[0, 0, 8] = 1.0  # leg 0 contact
    obs[0, 0, 9] = 0.05  # hip 1 angle
    obs[0, 0, 6] = 0.5  # knee 0 (+1 shifted)
    obs[0, 0, 11] = 0.2  # knee 1 (+1 shifted)
    return obs


def test_classic_phase_machine_by_hand() -> None:
    # First call: stay -> put down (hip 1 < 0.1) -> push off (leg 0 touches), in one call.
    # Targets then: hip0 0.1 (from put down), knee0 min(0.5, 0.1), knee1 1.0; no hip1 target.
    first = np.array([0.5 * 0.9 * 0.1, 0.5 * 4 * (0.1 - 0.5), 0.0, min(0.5 * 4 * 0.8, 1.0)])
    obs = push_off_obs()
    stateful = MultiwalkerHeuristic(1, 1, gait="classic")
    stateless = MultiwalkerHeuristic(1, 1, ref_stateless=True)
    assert stateless.gait == GAITS["classic"]  # REF's controller: spec 3.10's constants
    np.testing.assert_allclose(stateful(obs)[0, 0], first, rtol=1e-6)
    np.testing.assert_allclose(stateless(obs)[0, 0], first, rtol=1e-6)
    assert stateful.phase[0, 0] == MultiwalkerHeuristic.PUSH_OFF
    # Second call: the stateful controller is still pushing off (no hip target any more);
    # REF's stateless one starts over and repeats its first answer.
    np.testing.assert_allclose(stateful(obs)[0, 0], [0.0, first[1], 0.0, first[3]], rtol=1e-6)
    np.testing.assert_allclose(stateless(obs)[0, 0], first, rtol=1e-6)
    # The supporting knee straightened past 0.88: the legs swap roles.
    obs[0, 0, 11] = 0.9
    stateful(obs)
    assert stateful.phase[0, 0] == MultiwalkerHeuristic.STAY and stateful.moving[0, 0] == 1


def test_classic_posture_terms_and_reset_mask() -> None:
    policy = MultiwalkerHeuristic(2, 3, gait="classic")
    obs = np.zeros((2, 3, 31), np.float32)
    obs[..., 0], obs[..., 1], obs[..., 3] = 0.2, 0.1, 0.01  # hull angle, angular speed, v_y
    obs[..., 9] = 0.5  # supporting hip above 0.1: stays on one leg
    a = policy(obs)
    hip_posture = -(0.9 * (0.0 - 0.2) - 1.5 * 0.1)
    want = 0.5 * np.array([0.9 * 1.1 + hip_posture, 4 * (-0.6) - 0.15, hip_posture, 4 * 0.1 - 0.15])
    np.testing.assert_allclose(a, np.broadcast_to(np.clip(want, -1, 1), a.shape), rtol=1e-5)
    policy.phase[:] = MultiwalkerHeuristic.PUSH_OFF
    policy.moving[:] = 1
    policy.reset(np.array([False, True]))
    assert (policy.phase[0] == MultiwalkerHeuristic.PUSH_OFF).all() and (
        policy.moving[0] == 1
    ).all()
    assert (policy.phase[1] == MultiwalkerHeuristic.STAY).all() and (policy.moving[1] == 0).all()
    with pytest.raises(ValueError, match="leading shape"):
        policy(np.zeros((1, 3, 31)))


def test_box2d24_gait_by_hand() -> None:
    g = GAITS["box2d24"]
    assert MultiwalkerHeuristic(1, 1).gait == g  # the default
    obs = push_off_obs()  # supporting hip 0.05 < behind, leg 0 on the ground
    obs[0, 0, 0], obs[0, 0, 1], obs[0, 0, 2] = 0.1, 0.2, 0.3  # hull angle, spin, v_x
    obs[0, 0, 4] = 0.1  # moving hip not yet swung past g.swung (0.2): stays on one leg
    policy = MultiwalkerHeuristic(1, 1)
    a = policy(obs)[0, 0]
    assert policy.phase[0, 0] == MultiwalkerHeuristic.STAY
    pitch_target = g.lean_per_speed * (0.3 - g.lean_speed)
    pitch = -(g.pitch_gain * (pitch_target - 0.1) - g.pitch_damping * 0.2)
    knee1 = g.support_knee  # the supporting knee's target starts at its ceiling
    want = g.action_scale * np.array(
        [
            g.hip_gain * (g.swing_hip - 0.1) + pitch,
            g.knee_gain * (g.swing_knee - 0.5),
            pitch,
            g.knee_gain * (knee1 - 0.2),
        ]
    )
    np.testing.assert_allclose(a, np.clip(want, -1, 1), rtol=1e-5)
    obs[0, 0, 4] = 0.3  # swung: put down, and leg 0 touches, so push off in the same call
    obs[0, 0, 2] = 0.1  # (slower than swap_speed * speed, which would swap the legs at once)
    policy(obs)
    assert policy.phase[0, 0] == MultiwalkerHeuristic.PUSH_OFF
    assert policy.knee[0, 0] == pytest.approx(0.5)  # min(moving knee 0.5, support_knee 0.8)


def test_gait_argument() -> None:
    custom = dataclasses.replace(GAITS["classic"], speed=0.2)
    assert MultiwalkerHeuristic(1, 1, gait=custom).gait.speed == 0.2
    with pytest.raises(ValueError, match="gait must be one of"):
        MultiwalkerHeuristic(1, 1, gait="fast")
    with pytest.raises(TypeError, match="gait must be a str or a GaitParams"):
        MultiwalkerHeuristic(1, 1, gait={"speed": 0.2})
    assert isinstance(GAITS["box2d24"], GaitParams)


class ZeroPolicy:
    def __init__(self, env) -> None:
        self.shape = (env.num_envs, env.num_agents, 4)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(self.shape, np.float32)

    def reset(self, mask=None) -> None:
        pass


def evaluate(env, policy, episodes: int) -> tuple[float, float, float]:
    """Mean and standard error of the global return of the first episodes, and the mean
    package progress per episode (metres)."""
    obs, _ = env.reset(seed=0)
    policy.reset(None)
    start = np.array([env.get_state(e).package[0] for e in range(env.num_envs)])
    last = start.copy()
    returns: list[float] = []
    progress: list[float] = []
    while len(returns) < episodes:
        obs, _, _, _, info = env.step(policy(obs))
        done = info["_episode"]
        returns += info["episode"]["global_return"][done].tolist()
        progress += (last - start)[done].tolist()
        policy.reset(done)
        now = np.array([env.get_state(e).package[0] for e in range(env.num_envs)])
        start = np.where(done, now, start)  # the autoreset episode's start
        last = now
    r = np.asarray(returns[:episodes])
    return r.mean(), r.std(ddof=1) / np.sqrt(episodes), float(np.mean(progress[:episodes]))


def test_heuristic_beats_random_and_zero_actions_in_the_paper_preset() -> None:
    # 64 episodes (python -m madrl_fast.demo multiwalker --preset paper): the gait about +27
    # (s.e. 4.3, most episodes reach the end of the course), random play -49 (2.6), zero actions
    # -44 (1.1), the classic constants -68 (2.4).  With 16 episodes each s.e. doubles; the
    # 3-s.e. margins on both sides still leave about 30 points to spare.
    with mf.make("multiwalker", num_envs=16, preset="paper") as env:
        heur = evaluate(env, make_policy(env), 16)
        rand = evaluate(env, RandomPolicy(env, seed=1), 16)
        zero = evaluate(env, ZeroPolicy(env), 16)
    assert heur[0] - 3 * heur[1] > rand[0] + 3 * rand[1], (heur, rand)
    assert heur[0] - 3 * heur[1] > zero[0] + 3 * zero[1], (heur, zero)
    assert heur[2] > 8.0, heur  # metres: most of the 11.7 m course


def test_heuristic_beats_random_in_the_pettingzoo_preset() -> None:
    with mf.make("multiwalker", num_envs=16, preset="pettingzoo", max_cycles=300) as env:
        heur = evaluate(env, make_policy(env), 32)
        rand = evaluate(env, RandomPolicy(env, seed=1), 32)
    assert heur[0] - 2 * heur[1] > rand[0] + 2 * rand[1], (heur, rand)


# REF's stateless gait carries the package forward in the paper preset, though its return is
# no better than random play's; the classic constants with persistent phases walk backwards
# there (see test_classic_gait_after_the_reset_step below).
@pytest.mark.parametrize(
    "preset, options",
    [("pettingzoo", {}), ("paper", dict(ref_stateless=True))],
)
def test_heuristic_moves_the_package_forward(preset: str, options: dict) -> None:
    with mf.make("multiwalker", num_envs=16, preset=preset, max_cycles=300) as env:
        heur = evaluate(env, make_policy(env, **options), 32)
        rand = evaluate(env, RandomPolicy(env, seed=1), 32)
    assert heur[2] > 0.5 and heur[2] > rand[2] + 0.5, (heur, rand)


def test_classic_gait_after_the_reset_step() -> None:
    # Paper preset, REF's reset: one zero-action step leaves every walker on both feet, knees
    # bent (-0.14 rad) under the hull and the package; the supporting hip (leg 1) is within
    # 0.1 of its as-built pose.  The first call therefore runs stay -> put down -> push off at
    # once and commands the supporting knee to straighten (a positive knee-1 action), but the
    # loaded knee folds further instead (mostly to about -0.88 rad, as with no torque at all)
    # and the limit holds.  Box2D 2.3 (multiwalker_v9 given the same zero step and action)
    # instead lets that knee overshoot its -0.1 upper limit, to +0.25 ... +0.74 rad in 23 of 24
    # walkers, which is what gives REF's walkers their first step forward.
    with mf.make("multiwalker", num_envs=4, preset="paper") as env:
        obs, _ = env.reset(seed=0)
        assert (obs[..., [8, 13]] == 1).all()  # both lower legs on the ground
        assert (obs[..., 9] < 0.1).all() and (np.abs(obs[..., [6, 11]] - 0.86) < 0.02).all()
        policy = MultiwalkerHeuristic(4, 2, gait="classic")
        action = policy(obs)
        assert (policy.phase == MultiwalkerHeuristic.PUSH_OFF).all()
        assert (action[..., 3] > 0.3).all() and (action[..., 1] == -1).all()
        after, *_ = env.step(action)
        # The Box2D 2.4 gait's first call waits for the swing instead: no push-off yet.
        tuned = MultiwalkerHeuristic(4, 2)
        tuned(obs)
        assert (tuned.phase == MultiwalkerHeuristic.STAY).all()
    knee1 = after[..., 11] - 1.0
    assert (knee1 < -0.3).all() and (knee1 < -0.8).mean() > 0.5, knee1
