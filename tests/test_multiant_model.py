"""Multi-Ant model generation (spec 4.2): geometry, joint tables, compiling and stepping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from madrl_fast.envs.counter_rng import CounterRng
from madrl_fast.envs.mujoco_gl import mujoco  # (not `import mujoco`: MUJOCO_GL first)
from madrl_fast.envs.multiant_model import (
    ankle_axis_and_range,
    ant_mjcf,
    compile_ant,
    leg_endpoint,
)


@pytest.mark.parametrize("n_legs", range(3, 11))
def test_models_compile_and_step(n_legs: int) -> None:
    model, tables = compile_ant(n_legs)
    assert (model.nq, model.nv, model.nu) == (7 + 2 * n_legs, 6 + 2 * n_legs, 2 * n_legs)
    assert model.nbody == 2 + 3 * n_legs  # world, torso, three per leg
    assert model.opt.timestep == 0.02 and model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    np.testing.assert_array_equal(model.actuator_ctrlrange, [[-150, 150]] * (2 * n_legs))
    assert tables.n_legs == n_legs
    np.testing.assert_array_equal(tables.neighbours[0], [n_legs - 1, 1])
    # The tables name the joints the names say.
    for i in range(n_legs):
        for k, kind in enumerate(("hip", "ankle")):
            j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{kind}_{i}")
            assert model.jnt_qposadr[j] == tables.qpos[i, k]
            assert model.actuator_trnid[tables.actuator[i, k], 0] == j
    data = mujoco.MjData(model)
    data.ctrl[:] = 1.0
    mujoco.mj_step(model, data, nstep=60)  # past the first bounces: standing on its feet
    assert np.isfinite(data.qpos).all() and 0.2 < data.qpos[2] < 0.8
    mujoco.mj_forward(model, data)
    assert np.abs(data.cfrc_ext).sum() > 0  # the accelerometer makes MuJoCo compute them


def test_four_legs_are_the_original_layout() -> None:
    ends = [leg_endpoint(i, 4, 0.282) for i in range(4)]
    d = round(0.282 / math.sqrt(2), 5)
    assert ends == [(d, d), (-d, d), (-d, -d), (d, -d)]
    model, _ = compile_ant(4)
    expected = {
        0: ((-1, 1, 0), (30, 70)),
        1: ((1, 1, 0), (-70, -30)),
        2: ((-1, 1, 0), (-70, -30)),
        3: ((1, 1, 0), (30, 70)),
    }
    for i, (axis, rng) in expected.items():
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"ankle_{i}")
        np.testing.assert_allclose(model.jnt_axis[j], np.array(axis) / math.sqrt(2))
        np.testing.assert_allclose(np.degrees(model.jnt_range[j]), rng)
        hip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"hip_{i}")
        np.testing.assert_allclose(np.degrees(model.jnt_range[hip]), (-30, 30))
    # Capsule lengths: hip segment |v|, ankle segment 2|v|.
    size = model.geom_size
    hip_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "hip_0_geom")
    ankle_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ankle_0_geom")
    assert size[ankle_geom, 1] == pytest.approx(2 * size[hip_geom, 1])
    assert 2 * size[ankle_geom, 1] == pytest.approx(2 * 0.282, abs=1e-4)


def test_quadrant_rule_at_the_boundaries() -> None:
    assert ankle_axis_and_range(0.1, 0.1) == ((-1, 1, 0), (30, 70))
    assert ankle_axis_and_range(0.0, 0.2) == ((-1, 1, 0), (30, 70))  # x >= 0, y >= 0 first
    assert ankle_axis_and_range(0.2, -0.1) == ((1, 1, 0), (30, 70))
    assert ankle_axis_and_range(-0.2, 0.0) == ((-1, 1, 0), (-70, -30))  # y = 0 is "y <= 0"
    assert ankle_axis_and_range(0.0, -0.2) == ((-1, 1, 0), (-70, -30))
    assert ankle_axis_and_range(-0.1, 0.1) == ((1, 1, 0), (-70, -30))
    # Three legs: 60°, 180° (y rounds to 0), 300°.
    assert leg_endpoint(1, 3, 0.282) == (-0.282, 0.0)


def test_bad_model_arguments() -> None:
    with pytest.raises(ValueError, match="n_legs"):
        ant_mjcf(2)
    with pytest.raises(ValueError, match="n_legs"):
        ant_mjcf(65)
    with pytest.raises(TypeError, match="n_legs"):
        ant_mjcf(4.0)
    with pytest.raises(ValueError, match="leg_length"):
        ant_mjcf(4, leg_length=-1.0)


def test_counter_rng_streams() -> None:
    a, b = CounterRng(5, seed=3), CounterRng(2, seed=3)
    first = a.normal(slice(None), 4001)
    assert first.shape == (5, 4001)
    # Env e's stream depends on (seed, e) and its own draw count only.
    np.testing.assert_array_equal(b.normal(slice(None), 4001), first[:2])
    np.testing.assert_array_equal(a.normal(np.array([1]), 7), b.normal(np.array([1]), 7))
    assert abs(first.mean()) < 0.03 and abs(first.std() - 1) < 0.03
    assert not np.array_equal(first[0], first[1])
    u = a.uniform(slice(None), 2000, -0.1, 0.1)
    assert u.min() >= -0.1 and u.max() < 0.1 and abs(u.mean()) < 0.005
    c = CounterRng(5, seed=4)
    assert not np.array_equal(c.normal(slice(None), 10), first[:, :10])
    a.seed(3)
    np.testing.assert_array_equal(a.normal(slice(None), 4001), first)
