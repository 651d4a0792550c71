"""Multi-Ant model generation (spec section 4.2) and the leg <-> MuJoCo index tables.

:func:`ant_mjcf` writes the MJCF of an ant with ``n_legs`` legs evenly spread around a spherical
torso; :func:`compile_ant` compiles it and builds the :class:`LegTables` that map agent (leg)
``i`` to its joints, actuators and bodies.  The tables are what the env's observation gather and
action scatter use; they are checked against the compiled model's names, so a change of the
generated tree that moved an index fails loudly instead of feeding a leg another leg's data.

Per leg ``i`` (direction ``α_i = 2π i/n + π/n``, endpoint ``(x_i, y_i) = leg_length·(cos α_i,
sin α_i)`` rounded to 5 decimals) the generated tree is::

    torso (free joint, sphere r 0.25 at height 0.75)
      leg_i      no joint; auxiliary capsule from the torso centre to (x_i, y_i)
        hip_i    at (x_i, y_i): hinge hip_i about z, range ±30°; capsule of the same vector
          ankle_i  at its end: hinge ankle_i (axis and range by quadrant); capsule of twice it

and two motors per leg, ``hip_i`` then ``ankle_i``, in leg order (ctrl range ±150, gear 1).
Timestep 0.02 s, RK4; joints default to armature 1, damping 1, limited; geoms to friction
(1, 0.5, 0.5), density 5, margin 0.01; the ground plane is 40 x 40.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from madrl_fast.envs.mujoco_gl import mujoco

MIN_LEGS = 3
MAX_LEGS = 64  # a generous cap: the hip circle has room for ~70 capsules of radius 0.08
TORSO_RADIUS = 0.25
TORSO_HEIGHT = 0.75
CAPSULE_RADIUS = 0.08
TIMESTEP_S = 0.02  # fixed by the model (REF ignores its ts/integrator arguments)
HIP_RANGE_DEG = 30.0
ANKLE_RANGE_DEG = (30.0, 70.0)
MOTOR_LIMIT = 150.0

# Root (free joint) coordinates before the legs' hinges.
ROOT_NQ = 7  # x, y, z, quaternion (w, x, y, z)
ROOT_NV = 6  # linear and angular velocity


def leg_endpoint(i: int, n_legs: int, leg_length: float) -> tuple[float, float]:
    """``(x_i, y_i)`` of leg ``i``: angle ``2π i/n + π/n``, rounded to 5 decimals."""
    alpha = 2 * math.pi * i / n_legs + math.pi / n_legs
    x = round(leg_length * math.cos(alpha), 5) + 0.0  # + 0.0 turns -0.0 into 0.0
    y = round(leg_length * math.sin(alpha), 5) + 0.0
    return x, y


def ankle_axis_and_range(x: float, y: float) -> tuple[tuple[int, int, int], tuple[float, float]]:
    """Ankle hinge axis and range (degrees) by the quadrant of the leg endpoint (spec 4.2).

    The tests are applied in this order, so boundary points (x or y = 0) fall where REF put them.
    """
    lo, hi = ANKLE_RANGE_DEG
    if x >= 0 and y >= 0:
        return (-1, 1, 0), (lo, hi)
    if x > 0 and y < 0:
        return (1, 1, 0), (lo, hi)
    if x <= 0 and y <= 0:
        return (-1, 1, 0), (-hi, -lo)
    return (1, 1, 0), (-hi, -lo)


def _num(value: float) -> str:
    return f"{value:.6g}"


def _leg_xml(i: int, x: float, y: float) -> str:
    axis, (lo, hi) = ankle_axis_and_range(x, y)
    r = _num(CAPSULE_RADIUS)
    return f"""
      <body name="leg_{i}" pos="0 0 0">
        <geom name="aux_{i}_geom" type="capsule" size="{r}" fromto="0 0 0 {_num(x)} {_num(y)} 0"/>
        <body name="hip_{i}" pos="{_num(x)} {_num(y)} 0">
          <joint name="hip_{i}" type="hinge" axis="0 0 1" range="{-HIP_RANGE_DEG} {HIP_RANGE_DEG}"/>
          <geom name="hip_{i}_geom" type="capsule" size="{r}" fromto="0 0 0 {_num(x)} {_num(y)} 0"/>
          <body name="ankle_{i}" pos="{_num(x)} {_num(y)} 0">
            <joint name="ankle_{i}" type="hinge" axis="{axis[0]} {axis[1]} {axis[2]}"
                   range="{lo} {hi}"/>
            <geom name="ankle_{i}_geom" type="capsule" size="{r}"
                  fromto="0 0 0 {_num(2 * x)} {_num(2 * y)} 0"/>
          </body>
        </body>
      </body>"""


def ant_mjcf(n_legs: int, leg_length: float = 0.282) -> str:
    """The MJCF text of an ``n_legs`` ant (spec 4.2: the standard ant's torso and defaults)."""
    if isinstance(n_legs, bool) or not isinstance(n_legs, (int, np.integer)):
        raise TypeError(f"n_legs must be an integer, got {n_legs!r}")
    if not MIN_LEGS <= n_legs <= MAX_LEGS:
        raise ValueError(f"n_legs must be in [{MIN_LEGS}, {MAX_LEGS}], got {n_legs}")
    if not (isinstance(leg_length, (int, float)) and 0.01 <= leg_length <= 2.0):
        raise ValueError(f"leg_length must be a number in [0.01, 2], got {leg_length!r}")
    ends = [leg_endpoint(i, n_legs, float(leg_length)) for i in range(n_legs)]
    legs = "".join(_leg_xml(i, x, y) for i, (x, y) in enumerate(ends))
    motors = "".join(
        f'\n    <motor name="{kind}_{i}" joint="{kind}_{i}" gear="1" ctrllimited="true"'
        f' ctrlrange="{-MOTOR_LIMIT} {MOTOR_LIMIT}"/>'
        for i in range(n_legs)
        for kind in ("hip", "ankle")
    )
    # conaffinity 0 on the ant, 1 on the floor: the ant touches the ground, never itself.  The
    # accelerometer is there for its side effect: without a sensor that needs them, MuJoCo's
    # forward pass skips the external contact wrenches (cfrc_ext) that observation and reward use.
    return f"""<mujoco model="multiant_{n_legs}">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="{TIMESTEP_S}" integrator="RK4"/>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <geom condim="3" conaffinity="0" density="5.0" friction="1 0.5 0.5" margin="0.01"
          rgba="0.8 0.6 0.4 1"/>
  </default>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light directional="true" pos="0 0 3" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" pos="0 0 0" size="40 40 40" conaffinity="1"
          rgba="0.8 0.9 0.8 1"/>
    <body name="torso" pos="0 0 {TORSO_HEIGHT}">
      <site name="torso_site" pos="0 0 0"/>
      <joint name="root" type="free" armature="0" damping="0" limited="false"/>
      <geom name="torso_geom" type="sphere" size="{TORSO_RADIUS}" pos="0 0 0"/>{legs}
    </body>
  </worldbody>
  <actuator>{motors}
  </actuator>
  <sensor>
    <accelerometer name="torso_accelerometer" site="torso_site"/>
  </sensor>
</mujoco>
"""


@dataclass(frozen=True)
class LegTables:
    """Agent (leg) ``i`` <-> MuJoCo indices, each an int array with one row per leg.

    ==============  ==========  ================================================
     table           shape       content
    ==============  ==========  ================================================
     ``qpos``        (n, 2)      qpos addresses of hip_i, ankle_i  (7 + 2i, 8 + 2i)
     ``qvel``        (n, 2)      qvel (dof) addresses of hip_i, ankle_i (6 + 2i, 7 + 2i)
     ``actuator``    (n, 2)      actuator ids of motors hip_i, ankle_i (2i, 2i + 1)
     ``bodies``      (n, 3)      body ids of leg_i, hip_i, ankle_i (2 + 3i, 3 + 3i, 4 + 3i)
     ``neighbours``  (n, 2)      left and right neighbour legs (i - 1, i + 1 mod n)
    ==============  ==========  ================================================
    """

    qpos: np.ndarray
    qvel: np.ndarray
    actuator: np.ndarray
    bodies: np.ndarray
    neighbours: np.ndarray
    torso_body: int

    @property
    def n_legs(self) -> int:
        return len(self.qpos)


def leg_tables(model: mujoco.MjModel, n_legs: int) -> LegTables:
    """Looks every leg's joints, motors and bodies up by name, and checks the layout is the
    leg-major one the tables document (so that actions and observations can be reshaped)."""

    def ids(kind: mujoco.mjtObj, names: list[str]) -> np.ndarray:
        found = np.array([mujoco.mj_name2id(model, kind, name) for name in names], np.int64)
        if (found < 0).any():
            raise RuntimeError(f"generated ant model lacks {names[int(np.argmin(found))]}")
        return found

    legs = range(n_legs)
    legs_arr = np.arange(n_legs)
    joints = ids(mujoco.mjtObj.mjOBJ_JOINT, [f"{k}_{i}" for i in legs for k in ("hip", "ankle")])
    motors = ids(mujoco.mjtObj.mjOBJ_ACTUATOR, [f"{k}_{i}" for i in legs for k in ("hip", "ankle")])
    bodies = ids(
        mujoco.mjtObj.mjOBJ_BODY, [f"{k}_{i}" for i in legs for k in ("leg", "hip", "ankle")]
    )
    tables = LegTables(
        qpos=model.jnt_qposadr[joints].reshape(n_legs, 2).astype(np.int64),
        qvel=model.jnt_dofadr[joints].reshape(n_legs, 2).astype(np.int64),
        actuator=motors.reshape(n_legs, 2),
        bodies=bodies.reshape(n_legs, 3),
        neighbours=np.stack([(legs_arr - 1) % n_legs, (legs_arr + 1) % n_legs], 1),
        torso_body=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "torso")),
    )
    flat = np.arange(2 * n_legs).reshape(n_legs, 2)
    expected = {
        "qpos": ROOT_NQ + flat,
        "qvel": ROOT_NV + flat,
        "actuator": flat,
        "bodies": 2 + np.arange(3 * n_legs).reshape(n_legs, 3),
    }
    for name, want in expected.items():
        if not np.array_equal(getattr(tables, name), want):
            raise RuntimeError(f"generated ant model: unexpected {name} layout")
    if (model.nq, model.nv, model.nu) != (ROOT_NQ + 2 * n_legs, ROOT_NV + 2 * n_legs, 2 * n_legs):
        raise RuntimeError("generated ant model: unexpected nq/nv/nu")
    return tables


def compile_ant(n_legs: int, leg_length: float = 0.282) -> tuple[mujoco.MjModel, LegTables]:
    """The compiled model of an ``n_legs`` ant and its leg tables."""
    model = mujoco.MjModel.from_xml_string(ant_mjcf(n_legs, leg_length))
    return model, leg_tables(model, n_legs)
