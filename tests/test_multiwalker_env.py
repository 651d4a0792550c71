"""Behaviour of the Multi-Walker env: observation layout, terrain, physics, falls and their
penalties, the REF/MNT quirk flags, profiling, the kernel's own refusals and Multi-Walker-only
errors.  The contract every task shares (spaces, views, seeding, autoreset, statistics, generic
errors, close) is in ``test_env_contract.py`` and ``test_pettingzoo_contract.py``."""

from __future__ import annotations

import numpy as np
import pytest

import madrl_fast as mf
from madrl_fast._native import ffi, lib
from madrl_fast.envs.base import ClosedEnvError
from madrl_fast.envs.multiwalker import MultiwalkerConfig, to_struct
from tests.env_helpers import zeros

PRESETS = ("paper", "pettingzoo")
HIP0, KNEE0, CONTACT0, HIP1, KNEE1, CONTACT1 = 4, 6, 8, 9, 11, 13
LIDAR0, LEFT, RIGHT, PACKAGE = 14, 24, 26, 28
HULL_TOP, PACKAGE_HALF_H = 9 / 30, 5 / 30
TERRAIN_HEIGHT, LEG_H, LEG_DOWN, LIDAR_RANGE = 400 / 30 / 4, 34 / 30, -8 / 30, 160 / 30


def run_until_done(env, policy, limit: int = 1000):
    """Steps env 0 until its episode ends; returns the last step's outputs and the state
    before it."""
    obs, _ = env.reset(seed=0)
    for _ in range(limit):
        before = env.get_state(0)
        obs, rew, term, trunc, info = env.step(policy(obs))
        if term[0] or trunc[0]:
            return rew.copy(), term[0], trunc[0], info, before
    raise AssertionError("the episode did not end")


# ------------------------------------------------------------------ layout and terrain ---


@pytest.mark.parametrize(
    "preset, options, n, obs_dim",
    [
        ("paper", {}, 2, 32),
        ("pettingzoo", {}, 3, 31),
        ("paper", dict(one_hot=True, n_walkers=5), 5, 71),
        ("paper", dict(include_id=False), 2, 31),
        ("pettingzoo", dict(n_walkers=10), 10, 31),
        ("paper", dict(n_walkers=12), 12, 32),
    ],
)
def test_observation_length_id_columns_and_fall_counters(
    preset: str, options: dict, n: int, obs_dim: int
) -> None:
    with mf.make("multiwalker", num_envs=3, preset=preset, **options) as env:
        assert env.num_agents == n and env.config.obs_dim == obs_dim
        assert env.single_observation_space.shape == (obs_dim,)
        assert env.single_action_space.shape == (4,)
        assert (env.single_action_space.low == -1).all()
        obs, info = env.reset(seed=0)
        assert obs.shape == (3, n, obs_dim)
        obs, rew, term, trunc, info = env.step(zeros(env))
        assert info["falls"].shape == (3,)
        assert set(info["episode"]) == {
            "return",
            "local_return",
            "global_return",
            "length",
            "falls",
            "dropped",
            "finished",
        }
        if env.config.include_id and not env.config.one_hot:
            np.testing.assert_array_equal(
                obs[:, :, 31], np.tile(np.float32(np.arange(n) / n), (3, 1))
            )
        if env.config.one_hot:
            np.testing.assert_array_equal(obs[0, :, 31:], np.eye(40, dtype=np.float32)[:n])


def test_terrain_length_defaults() -> None:
    with (
        mf.make("multiwalker", n_walkers=3) as paper,
        mf.make("multiwalker", preset="pettingzoo") as pz,
    ):
        assert paper.get_state(0).terrain.shape == (75, 2)  # int(200 * 3 / 8)
        assert pz.get_state(0).terrain.shape == (200, 2)
        terrain = pz.get_state(0).terrain
        np.testing.assert_allclose(np.diff(terrain[:, 0]), 14 / 30, rtol=1e-12)
        np.testing.assert_array_equal(terrain[:21, 1], TERRAIN_HEIGHT)  # the flat start pad
        assert np.ptp(terrain[:, 1]) > 0.1


# -------------------------------------------------------------- episode ends and returns ---


def test_max_cycles_terminates_quirk() -> None:
    with mf.make("multiwalker", max_cycles=5, max_cycles_terminates=True) as quirk:
        quirk.reset(seed=0)
        for _ in range(5):
            _, _, term, trunc, _ = quirk.step(zeros(quirk))
        assert term[0] and not trunc[0]


@pytest.mark.parametrize("local_ratio", [1.0, 0.0, 0.3])
def test_team_return_is_the_mean_and_every_episode_end_has_a_cause(local_ratio: float) -> None:
    with mf.make("multiwalker", num_envs=4, n_walkers=3, local_ratio=local_ratio) as env:
        env.reset(seed=1)
        rng = np.random.default_rng(2)
        ended = np.zeros(4, bool)
        for _ in range(500):
            _, rew, term, trunc, info = env.step(rng.uniform(-1, 1, (4, 3, 4)))
            done = info["_episode"] & ~ended
            ep = info["episode"]
            for e in np.flatnonzero(done):
                local = ep["local_return"][e].astype(np.float64)
                np.testing.assert_allclose(ep["global_return"][e], local.mean(), rtol=1e-4)
                assert ep["falls"][e] >= 1 or ep["dropped"][e] or ep["finished"][e] or trunc[e]
            ended |= done
            if ended.all():
                break
        assert ended.all()


# -------------------------------------------------------------------------- physics ---


@pytest.mark.parametrize("preset", PRESETS)
def test_package_settles_on_the_hulls(preset: str) -> None:
    with mf.make("multiwalker", preset=preset) as env:
        env.reset(seed=3)
        start = env.get_state(0)
        assert start.package[1] - start.hulls[:, 1].max() > HULL_TOP + PACKAGE_HALF_H + 0.3
        heights = []
        for _ in range(40):
            env.step(zeros(env))
            heights.append(env.get_state(0).package[1])
        s = env.get_state(0)
        assert not s.game_over and not s.fallen.any()
        gap = s.package[1] - s.hulls[:, 1].max()
        assert HULL_TOP + PACKAGE_HALF_H - 0.05 < gap < HULL_TOP + PACKAGE_HALF_H + 0.1, gap
        assert abs(heights[-1] - heights[-2]) < 5e-3  # at rest, not falling
        assert abs(s.package[2]) < 0.05


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("policy", ["zero", "random"])
def test_joints_stay_within_limits(preset: str, policy: str) -> None:
    # Box2D's limits are soft: a few hundredths without torque, up to ~0.25 rad at full torque.
    tol = 0.1 if policy == "zero" else 0.3
    with mf.make("multiwalker", num_envs=4, preset=preset) as env:
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        for _ in range(200):
            acts = zeros(env) if policy == "zero" else rng.uniform(-1, 1, zeros(env).shape)
            obs, _, _, _, info = env.step(acts)
            live = np.abs(obs[..., :24]).sum(-1) > 0  # removed walkers observe zeros
            # MNT's first obs comes without a physics step: its knees start at angle 0,
            # outside the limit, until Box2D enforces it.
            live &= ~info["_episode"][:, None]
            for hip, knee in ((HIP0, KNEE0), (HIP1, KNEE1)):
                assert (obs[..., hip][live] > -0.8 - tol).all()
                assert (obs[..., hip][live] < 1.1 + tol).all()
                knee_angle = obs[..., knee][live] - 1.0
                assert (knee_angle > -1.6 - tol).all() and (knee_angle < -0.1 + tol).all()


def test_joint_angles_count_from_the_as_built_pose() -> None:
    # REF builds the legs tilted -0.05 / +0.05 and its joint definition takes the bodies' angle
    # difference as the reference angle, so at reset (MNT: no physics step) every hip reads 0,
    # not the tilt, and every knee reads angle 0 (+1 shifted).  Measured from the hull instead,
    # the hips read -0.05 / +0.05, the limits shift by the tilt, and the gait controller's
    # "supporting hip < 0.1" switch fires 0.05 rad early on one leg and late on the other.
    with mf.make("multiwalker", preset="pettingzoo") as env:
        obs, _ = env.reset(seed=0)
        s = env.get_state(0)
    np.testing.assert_allclose(s.legs[:, [0, 1], 2], -0.05, atol=1e-6)  # leg 0 built at -0.05
    np.testing.assert_allclose(s.legs[:, [2, 3], 2], 0.05, atol=1e-6)
    np.testing.assert_allclose(obs[0][:, [HIP0, HIP1]], 0.0, atol=1e-6)
    np.testing.assert_allclose(obs[0][:, [KNEE0, KNEE1]], 1.0, atol=1e-6)


def test_lidar_sees_ground_or_own_leg_by_collision_filter() -> None:
    # At reset on the flat start: REF filtering reports only the terrain (ray 0 straight
    # down from the hull at 2 leg heights above it); MNT's default categories let the ray
    # hit the walker's own lower leg hanging below the hull.
    with mf.make("multiwalker", reset_advances_one_step=False) as ref:
        obs, _ = ref.reset(seed=0)
        np.testing.assert_allclose(obs[0, :, LIDAR0], 2 * LEG_H / LIDAR_RANGE, atol=1e-5)
        assert (obs[0, :, LIDAR0 + 9] == 1.0).all()  # nothing within range at 1.35 rad
    with mf.make("multiwalker", preset="pettingzoo") as mnt:
        obs, _ = mnt.reset(seed=0)
        leg_top = -LEG_DOWN + LEG_H  # hull centre to the lower leg's top edge
        assert (obs[0, :, LIDAR0] < leg_top / LIDAR_RANGE + 0.01).all()
        assert (obs[0, :, LIDAR0] > 0.1).all()


@pytest.mark.parametrize("preset", PRESETS)
def test_hull_touching_ground_ends_with_the_penalties(preset: str) -> None:
    # With zero torque the legs fold and a hull hits the ground after ~100 steps.
    with mf.make("multiwalker", preset=preset, local_ratio=1.0) as env:
        fall, drop = env.config.fall_reward, env.config.drop_reward
        rew, term, trunc, info, before = run_until_done(
            env, lambda obs: np.zeros_like(obs[..., :4])
        )
        assert term and not trunc and info["falls"][0] >= 1 and info["episode"]["falls"][0] >= 1
        assert not info["episode"]["dropped"][0] and not before.fallen.any()
        fell = rew[0] < fall / 2 + (drop if preset == "pettingzoo" else 0.0)
        assert fell.sum() == info["falls"][0]
        shaping = 3.0  # angle and progress terms of one step stay far below the penalties
        if preset == "paper":  # faller -100; others nothing
            np.testing.assert_allclose(rew[0][fell], fall, atol=shaping)
            np.testing.assert_allclose(rew[0][~fell], 0.0, atol=shaping)
        else:  # faller -10 - 100; everyone the -100 failure penalty
            np.testing.assert_allclose(rew[0][fell], fall + drop, atol=shaping)
            np.testing.assert_allclose(rew[0][~fell], drop, atol=shaping)
    with mf.make("multiwalker", preset=preset) as shared:  # pettingzoo: shared mean
        rew, *_ = run_until_done(shared, lambda obs: np.zeros_like(obs[..., :4]))
        if preset == "pettingzoo":
            assert (rew[0] == rew[0, 0]).all() and rew[0, 0] < drop


def test_fall_without_termination_removal_and_repeated_penalty() -> None:
    kw = dict(preset="pettingzoo", terminate_on_fall=False, local_ratio=1.0, max_cycles=300)
    with mf.make("multiwalker", **kw) as once, mf.make("multiwalker", **kw) as kept:
        for env in (once, kept):
            env.reset(seed=0)
        paid = np.zeros(3)
        seen_removed = False
        removed = np.zeros(3, bool)  # before this step: the fall step still observes the faller
        for _ in range(300):
            obs, rew, term, trunc, info = kept.step(zeros(kept))
            s = kept.get_state(0)
            if term[0] or trunc[0]:
                break
            paid += rew[0] < -50
            if removed.any():
                seen_removed = True
                gone = np.flatnonzero(removed)
                assert (obs[0, gone, :31] == 0).all()  # removed walkers observe zeros
                for i in gone:  # and their neighbours see zeros where they were
                    if i > 0:
                        assert (obs[0, i - 1, RIGHT : RIGHT + 2] == 0).all()
                    if i < 2:
                        assert (obs[0, i + 1, LEFT : LEFT + 2] == 0).all()
                assert s.fallen[gone].all()
            removed = s.removed.copy()
        assert seen_removed
        assert paid.max() >= 2  # repeat_fall_penalty (MNT): paid again every step
    with mf.make("multiwalker", **kw, repeat_fall_penalty=False) as single:
        single.reset(seed=0)
        paid = np.zeros(3)
        for _ in range(300):
            _, rew, term, trunc, _ = single.step(zeros(single))
            if term[0] or trunc[0]:
                break
            paid += rew[0] < -50
        assert paid.max() == 1


def test_identical_push_and_reset_step() -> None:
    with mf.make("multiwalker", preset="pettingzoo") as mnt, mf.make("multiwalker") as ref:
        obs, _ = mnt.reset(seed=0)
        assert (obs[0, :, :4] == 0).all()  # no physics step at reset
        first = mnt.step(zeros(mnt))[0][0, :, 2].copy()
        np.testing.assert_allclose(first, first[0], rtol=0, atol=1e-6)  # the same push
        mnt.reset()
        np.testing.assert_allclose(mnt.step(zeros(mnt))[0][0, :, 2], first, atol=1e-6)
        obs, _ = ref.reset(seed=0)
        assert (obs[0, :, 2] != 0).all()  # REF: the obs after one zero-action step
        assert abs(obs[0, 0, 2] - obs[0, 1, 2]) > 1e-5  # independent pushes
        assert ref.get_state(0).step == 0


def test_profile_timers() -> None:
    with mf.make("multiwalker", num_envs=2, profile=True) as env:
        env.reset(seed=0)
        env.profile(clear=True)
        for _ in range(30):
            env.step(zeros(env))
        p = env.profile()
        assert p.env_steps == 60
        assert 0 < p.physics_s and 0 < p.lidar_s
        assert p.physics_s + p.lidar_s + p.build_s <= p.env_s <= p.call_s * 1.01
        assert 0 <= p.overhead < 1
        assert env.profile(clear=True).env_steps == 60
        assert env.profile().env_steps == 0
    with mf.make("multiwalker") as plain:
        with pytest.raises(RuntimeError, match="profile=True"):
            plain.profile()
    with pytest.raises(ClosedEnvError, match="closed"):
        plain.profile()


def test_render_frame() -> None:
    with mf.make("multiwalker", num_envs=2, preset="pettingzoo") as env:
        env.reset(seed=0)
        for _ in range(5):
            env.step(zeros(env))
        frame = env.render(1)
        assert frame.shape == (400, 600, 3) and frame.dtype == np.uint8
        for colour in ((130, 60, 220), (90, 170, 80), (150, 110, 60), (230, 40, 40)):
            assert (frame == colour).all(-1).sum() > 5, colour  # hull, grass, package, ray
        assert not np.array_equal(frame, env.render(0))


# -------------------------------------------------------------------------- bad input ---


@pytest.mark.parametrize(
    "options, error, match",
    [
        (dict(n_walkers=1), ValueError, "n_walkers"),
        (dict(n_walkers=65), ValueError, "n_walkers"),
        (dict(terrain_length=30), ValueError, "terrain_length"),
        (dict(terrain_length=-1), ValueError, "terrain_length"),
        (dict(position_noise=-1.0), ValueError, "position_noise"),
        (dict(local_ratio=1.5), ValueError, "local_ratio"),
        (dict(one_hot=True, include_id=False), ValueError, "one_hot"),
        (dict(one_hot=True, n_walkers=41), ValueError, "one_hot"),
    ],
)
def test_invalid_config(options: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        mf.make("multiwalker", **options)


def test_kernel_refuses_bad_config_and_null_pointers() -> None:
    cfg = to_struct(MultiwalkerConfig(), num_envs=1, num_threads=1, seed=0)
    cfg.n_walkers = 1  # bypasses Python validation: the kernel must still refuse it
    out = ffi.new("MadrlMultiwalker **")
    assert lib.madrl_multiwalker_create(cfg, out) == lib.MADRL_ERR_ARG
    assert out[0] == ffi.NULL
    assert "n_walkers" in ffi.string(lib.madrl_last_error()).decode()
    cfg.n_walkers, cfg.terrain_length = 3, 40
    assert lib.madrl_multiwalker_create(cfg, out) == lib.MADRL_ERR_ARG
    assert "terrain_length" in ffi.string(lib.madrl_last_error()).decode()
    dims = ffi.new("MadrlMultiwalkerDims *")
    assert lib.madrl_multiwalker_dims(ffi.NULL, dims) == lib.MADRL_ERR_ARG
    assert lib.madrl_multiwalker_reset(ffi.NULL, 0, 0, ffi.new("float[4]")) == lib.MADRL_ERR_ARG
    lib.madrl_multiwalker_destroy(ffi.NULL)  # documented as safe
    with mf.make("multiwalker") as env:
        step_out = ffi.new("MadrlMultiwalkerStepOut *")  # all NULL
        acts = ffi.new("float[8]")
        assert lib.madrl_multiwalker_step(env._handle, acts, step_out) == lib.MADRL_ERR_ARG
        assert "output buffer" in ffi.string(lib.madrl_last_error()).decode()
        state = ffi.new("MadrlMultiwalkerState *")
        assert lib.madrl_multiwalker_get_state(env._handle, 0, state) == lib.MADRL_ERR_ARG
        assert lib.madrl_multiwalker_get_state(env._handle, 1, state) == lib.MADRL_ERR_ARG
        assert "env_index" in ffi.string(lib.madrl_last_error()).decode()
        prof = ffi.new("MadrlMultiwalkerProfile *")
        assert lib.madrl_multiwalker_profile(env._handle, 0, prof) == lib.MADRL_ERR_STATE
        dims_ok = ffi.new("MadrlMultiwalkerDims *")
        assert lib.madrl_multiwalker_dims(env._handle, dims_ok) == lib.MADRL_OK
        assert (dims_ok.n_agents, dims_ok.obs_dim, dims_ok.act_dim) == (2, 32, 4)
        assert (dims_ok.n_lidar, dims_ok.terrain_length) == (10, 50)


def test_out_of_box_actions_act_like_the_bound() -> None:
    with mf.make("multiwalker") as big, mf.make("multiwalker") as bound:
        big.reset(seed=1)
        bound.reset(seed=1)
        rng = np.random.default_rng(0)
        for _ in range(30):
            acts = rng.uniform(-1, 1, (1, 2, 4)) * rng.choice([1.0, 5.0], (1, 2, 4))
            o1, r1, *_ = big.step(acts)
            o2, r2, *_ = bound.step(np.clip(acts, -1, 1))
            np.testing.assert_array_equal(o1, o2)
            np.testing.assert_array_equal(r1, r2)


def test_ref_lidar_first_hit_never_reads_nearer_than_the_nearest_hit() -> None:
    # The lidar does not act on the physics, so both envs follow the same trajectory; with
    # MNT's filtering a ray often crosses a leg and the ground, and REF's first reported
    # fixture is then not always the nearest.
    kw = dict(preset="pettingzoo", num_envs=4)
    with (
        mf.make("multiwalker", **kw) as nearest,
        mf.make("multiwalker", ref_lidar_first_hit=True, **kw) as first,
    ):
        nearest.reset(seed=0)
        first.reset(seed=0)
        rng = np.random.default_rng(0)
        farther = 0
        for _ in range(100):
            acts = rng.uniform(-1, 1, (4, 3, 4))
            o_near, r_near, *_ = nearest.step(acts)
            o_first, r_first, *_ = first.step(acts)
            np.testing.assert_array_equal(r_near, r_first)
            lidar_near, lidar_first = o_near[..., 14:24], o_first[..., 14:24]
            assert (lidar_near <= lidar_first).all()
            np.testing.assert_array_equal(o_near[..., :14], o_first[..., :14])
            farther += int((lidar_near < lidar_first).sum())
        assert farther > 0
