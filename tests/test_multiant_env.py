"""Behaviour of the Multi-Ant env: one observation length and one team reward for any leg
count, noise, observations and rewards against plain MuJoCo, termination, rendering and
Multi-Ant-only errors.  The contract every task shares (spaces, views, seeding, autoreset,
statistics, generic errors, close) is in ``test_env_contract.py`` and
``test_pettingzoo_contract.py``."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import madrl_fast as mf
from madrl_fast.envs.mujoco_gl import mujoco  # (not `import mujoco`: MUJOCO_GL first)
from madrl_fast.envs.multiant import MultiAntState
from madrl_fast.envs.multiant_model import compile_ant

NOISELESS = dict(pos_noise=0.0, vel_noise=0.0, force_noise=0.0)


# ------------------------------------------------------------- layout and team reward ---


@pytest.mark.parametrize("n_legs", [3, 4, 7, 10])
def test_one_observation_length_and_one_team_reward_for_any_leg_count(n_legs: int) -> None:
    with mf.make("multiant", num_envs=3, n_legs=n_legs, max_cycles=3) as env:
        assert env.num_agents == n_legs  # the legs are the agents
        assert env.single_observation_space.shape == (41,)
        space = env.single_action_space
        assert space.shape == (2,) and (space.low == -1).all() and (space.high == 1).all()
        obs, info = env.reset(seed=1)
        assert obs.shape == (3, n_legs, 41)
        for _ in range(3):
            obs, rew, term, trunc, info = env.step(np.zeros((3, n_legs, 2)))
            assert (rew == rew[:, :1]).all()  # one team reward for every leg
        assert trunc.all()
        ep = info["episode"]
        assert set(ep) == {"return", "local_return", "global_return", "length"}
        np.testing.assert_array_equal(ep["return"], ep["local_return"])
        np.testing.assert_array_equal(ep["global_return"], ep["return"][:, 0])


def test_reset_noise() -> None:
    with mf.make("multiant", num_envs=64, **NOISELESS) as env:
        env.reset(seed=0)
        qpos0 = env.model.qpos0
        qpos = np.stack([env.get_state(e).qpos for e in range(64)])
        qvel = np.stack([env.get_state(e).qvel for e in range(64)])
        dq = qpos - qpos0
        assert np.abs(dq).max() <= 0.1 and np.abs(dq).max() > 0.09
        assert abs(dq.mean()) < 0.01 and abs(dq.std() - 0.2 / np.sqrt(12)) < 0.005
        assert abs(qvel.mean()) < 0.01 and abs(qvel.std() - 0.1) < 0.005


def test_observation_noise_std() -> None:
    with (
        mf.make("multiant", num_envs=8) as noisy,
        mf.make("multiant", num_envs=8, **NOISELESS) as clean,
    ):
        noisy.reset(seed=1)
        clean.reset(seed=1)  # same stream: same reset state, noise only in the observation
        diff = (noisy._obs.astype(np.float64) - clean._obs).reshape(-1, 41)
        assert abs(diff.std() - 1e-3) < 1e-4
        for e in range(8):
            assert np.array_equal(noisy.get_state(e).qpos, clean.get_state(e).qpos)


# --------------------------------------------------- observation and reward vs MuJoCo ---


def mujoco_transition(n_legs: int, qpos, qvel, ctrl, frame_skip: int = 5):
    """A plain MjData reference: the data before and after one env step."""
    model, tables = compile_ant(n_legs)
    before = mujoco.MjData(model)
    before.qpos[:], before.qvel[:] = qpos, qvel
    mujoco.mj_forward(model, before)
    after = mujoco.MjData(model)
    after.qpos[:], after.qvel[:], after.ctrl[:] = qpos, qvel, ctrl
    mujoco.mj_step(model, after, nstep=frame_skip)
    mujoco.mj_forward(model, after)
    return model, tables, before, after


def expected_obs(data, tables, leg: int) -> np.ndarray:
    n = tables.n_legs
    left, right = (leg - 1) % n, (leg + 1) % n
    parts = [data.qpos[2:7], data.qvel[0:6]]
    for j in (leg, left, right):
        parts += [data.qpos[7 + 2 * j : 9 + 2 * j], data.qvel[6 + 2 * j : 8 + 2 * j]]
    for body in (f"leg_{leg}", f"hip_{leg}", f"ankle_{leg}"):
        parts.append(np.clip(data.body(body).cfrc_ext, -1, 1))
    return np.concatenate(parts)


@pytest.mark.parametrize("n_legs", [4, 6])
def test_observation_and_reward_match_mujoco_state(n_legs: int) -> None:
    rng = np.random.default_rng(0)
    with mf.make("multiant", num_envs=2, n_legs=n_legs, **NOISELESS) as env:
        env.reset(seed=0)
        # A known state standing on the ground: settle with zero torques first.
        for _ in range(12):
            env.step(np.zeros((2, n_legs, 2)))
        state = env.get_state(1)
        state.qvel = state.qvel + rng.normal(0, 0.5, state.qvel.shape)
        obs0 = env.set_state(1, state).copy()
        action = rng.uniform(-2, 2, (n_legs, 2))  # beyond the box: REF does not clip
        acts = np.zeros((2, n_legs, 2))
        acts[1] = action
        obs, rew, term, trunc, info = env.step(acts)
        model, tables, before, after = mujoco_transition(
            n_legs, state.qpos, state.qvel, action.ravel()
        )
        torso = tables.torso_body
        assert not term[1] and not trunc[1]
        for leg in range(n_legs):
            np.testing.assert_allclose(obs0[leg], expected_obs(before, tables, leg), atol=1e-6)
            np.testing.assert_allclose(obs[1, leg], expected_obs(after, tables, leg), atol=1e-6)
        wrenches = np.clip(after.cfrc_ext, -1, 1)
        assert np.abs(wrenches).sum() > 0.5  # contacts do take part
        forward = (after.subtree_com[torso, 0] - before.subtree_com[torso, 0]) / 0.1
        expected = forward - 0.5 * (action**2).sum() - 0.5e-3 * (wrenches**2).sum() + 1.0
        np.testing.assert_allclose(rew[1], expected, rtol=1e-5, atol=1e-5)
        # The control cost here is large and varies with the action: the formula is exercised.
        assert 0.5 * (action**2).sum() > 1.0


def test_clip_actions_option() -> None:
    def final_state(clip: bool, scale: float):
        with mf.make("multiant", clip_actions=clip) as env:
            env.reset(seed=2)
            acts = np.full((1, 4, 2), scale)
            _, rew, *_ = env.step(acts)
            return env.get_state(0).qpos, float(rew[0, 0])

    q_clip, r_clip = final_state(True, 5.0)
    q_one, r_one = final_state(False, 1.0)
    q_big, r_big = final_state(False, 5.0)
    assert np.array_equal(q_clip, q_one) and r_clip == r_one
    assert not np.array_equal(q_big, q_one) and r_big < r_one - 40  # 0.5 * 8 * (25 - 1)


# ------------------------------------------------------------------------ termination ---


def test_termination_on_height_and_same_step_autoreset() -> None:
    # healthy_z_min 0.6 (default 0.26): a torso thrown downwards from 0.65 passes it in one step.
    with mf.make("multiant", num_envs=3, healthy_z_min=0.6, **NOISELESS) as env:
        env.reset(seed=3)
        low, high = env.get_state(0), env.get_state(2)
        low.qpos, low.qvel = low.qpos.copy(), np.zeros_like(low.qvel)
        low.qpos[2], low.qvel[2] = 0.65, -3.0
        high.qpos = high.qpos.copy()
        high.qpos[2] = 1.6  # above 1.0 (falls ~5 cm in one step)
        env.set_state(0, low)
        env.set_state(2, high)
        obs, rew, term, trunc, info = env.step(np.zeros((3, 4, 2)))
        assert term.tolist() == [True, False, True] and not trunc.any()
        assert info["_final_obs"].tolist() == [True, False, True]
        final = info["final_obs"]
        assert final[0, 0, 0] < 0.6 and final[2, 0, 0] > 1.0  # obs[0] is the torso height
        # obs already belongs to the next episode: reset pose, step counter 0.
        assert 0.64 < obs[0, 0, 0] < 0.86 and 0.64 < obs[2, 0, 0] < 0.86
        assert env.get_state(0).step == 0 and env.get_state(1).step == 1
        ep = info["episode"]
        assert ep["length"][0] == ep["length"][2] == 1
        np.testing.assert_allclose(ep["return"][[0, 2]], rew[[0, 2]], rtol=1e-6)
        obs, rew, term, trunc, info = env.step(np.zeros((3, 4, 2)))
        assert not term[[0, 2]].any()  # the reset envs run on


def test_termination_when_mujoco_resets_an_unstable_simulation(monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warning to ./MUJOCO_LOG.TXT
    with mf.make("multiant", num_envs=2) as env:
        env.reset(seed=0)
        s = env.get_state(1)
        s.qvel = np.full_like(s.qvel, 1e12)  # finite, but MuJoCo rejects it as unstable
        env.set_state(1, s)
        _, _, term, trunc, _ = env.step(np.zeros((2, 4, 2)))
        assert term.tolist() == [False, True] and not trunc.any()


# -------------------------------------------------------------------------- bad inputs ---


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(n_legs=2), ValueError, "n_legs"),
        (dict(n_legs=65), ValueError, "n_legs"),
        (dict(frame_skip=0), ValueError, "frame_skip"),
        (dict(pos_noise=-1.0), ValueError, "pos_noise"),
        (dict(healthy_z_min=0.5, healthy_z_max=0.4), ValueError, "healthy_z_max"),
    ],
)
def test_bad_configs_are_rejected(kwargs: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        mf.make("multiant", **kwargs)


def test_bad_state_is_rejected() -> None:
    with mf.make("multiant", num_envs=2) as env:
        s = env.get_state(0)
        with pytest.raises(ValueError, match="qpos must have shape"):
            env.set_state(0, MultiAntState(s.qpos[:-1], s.qvel))
        with pytest.raises(ValueError, match="finite"):
            env.set_state(0, MultiAntState(s.qpos, s.qvel * np.nan))


# --------------------------------------------------------------------------- rendering ---


def test_render_frames_show_the_ant() -> None:
    with mf.make("multiant", num_envs=2, n_legs=5) as env:
        env.reset(seed=0)
        env.step(np.ones((2, 5, 2)))
        frame = env.render(1)
        assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
        rgb = frame.astype(int)
        ant = (rgb[..., 0] > rgb[..., 1] + 30) & (rgb[..., 1] > rgb[..., 2] + 20)  # orange-brown
        assert 2_000 < ant.sum() < 0.5 * ant.size  # the floor is green-white, the sky black
        s = env.get_state(1)
        s.qpos = s.qpos.copy()
        s.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # upside down: another picture
        env.set_state(1, s)
        assert not np.array_equal(env.render(1), frame)


def test_render_without_an_opengl_backend_is_a_clear_error(tmp_path) -> None:
    # GLFW without a display cannot start: the env must say what to install, not crash.
    code = "import numpy as np, madrl_fast as mf\nenv = mf.make('multiant')\nenv.render(0)\n"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = os.pathsep.join([root, env.get("PYTHONPATH", "")])
    done = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 1, done.stderr  # a Python exception, not a signal
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("RuntimeError: MuJoCo's offscreen renderer could not start")
    assert "MUJOCO_GL=glfw" in last and "libegl1" in last and "libosmesa6" in last
