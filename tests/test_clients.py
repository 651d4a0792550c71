"""The ecosystem clients (issue 21): copies, the ``pettingzoo`` presets as drop-ins, the native
vector views, and the real clients -- SuperSuit's tutorial pipeline with Stable-Baselines3, SB3
on ``mf.sb3_vec_env``, Gymnasium-style loops on ``mf.gymnasium_vector_env`` and one RLlib PPO
iteration through ``ParallelPettingZooEnv``.

The client libraries are the ``clients`` extra (CI installs it); a test whose library is
missing is skipped with the reason.  Learning runs are a few thousand steps: they show that the
pipelines run unchanged end to end (``learn`` and ``evaluate_policy``), not what they learn.
"""

from __future__ import annotations

import copy
import inspect
import os
import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import madrl_fast as mf
from madrl_fast import registry
from tests.env_helpers import config_params

CASES = config_params()
ROOT = Path(__file__).resolve().parent.parent

cloudpickle = pytest.importorskip("cloudpickle")

COPIERS = {
    "pickle": lambda x: pickle.loads(pickle.dumps(x)),
    "cloudpickle": lambda x: cloudpickle.loads(cloudpickle.dumps(x)),
    "deepcopy": copy.deepcopy,
}


def random_batch(env, rng: np.random.Generator) -> np.ndarray:
    space = env.single_action_space
    shape = (env.num_envs, env.num_agents)
    if isinstance(space, gym.spaces.Discrete):
        return rng.integers(0, space.n, shape)
    return rng.uniform(-1, 1, (*shape, *space.shape)).astype(np.float32)


def trace(env, steps: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        obs, rew, term, trunc, _ = env.step(random_batch(env, rng))
        out += [obs.copy(), rew.copy(), term.copy(), trunc.copy()]
    return out


def same(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


# ------------------------------------------------------------------------- 1. copies ---


@pytest.mark.parametrize("how", list(COPIERS))
@pytest.mark.parametrize("task, config", CASES)
def test_a_fresh_or_seeded_copy_plays_the_same_episodes_independently(task, config, how):
    copier = COPIERS[how]
    env = mf.make(task, num_envs=2, seed=5, **config)
    twin = copier(env)  # freshly made
    assert type(twin) is type(env) and twin.config == env.config and twin is not env
    assert twin._obs is not env._obs
    np.testing.assert_array_equal(twin._obs, env._obs)
    steps = 2 * config["max_cycles"] + 3  # across episode ends
    assert same(trace(twin, steps), trace(env, steps))
    env.reset(seed=9)
    seeded = copier(env)  # just reset with a seed: continues as the original does
    kept = env._obs.copy()
    first = trace(seeded, 6)
    np.testing.assert_array_equal(env._obs, kept)  # stepping the copy left the original alone
    assert same(first, trace(env, 6))
    env.close()
    seeded.close()
    twin.close()
    closed = copier(env)
    assert closed.closed


@pytest.mark.parametrize("task, config", CASES)
def test_a_copy_of_a_stepped_env_holds_its_state(task, config):
    env = mf.make(task, num_envs=2, seed=1, **config)
    env.reset(seed=4)
    trace(env, 3)
    twin = pickle.loads(pickle.dumps(env))
    if hasattr(env, "set_state"):  # rebuilt, reset with seed 4, each env's state set
        for i in range(2):
            ours, theirs = env.get_state(i), twin.get_state(i)
            for name, value in vars(ours).items():
                np.testing.assert_array_equal(getattr(theirs, name), value, err_msg=name)
        again = pickle.loads(pickle.dumps(twin))  # and copies again with it
        assert again.get_state(1).step == env.get_state(1).step == 3
        again.close()
    else:  # Multi-Walker: no set_state; the copy starts a fresh episode (of seed 4)
        assert twin.get_state(0).step == 0 and env.get_state(0).step == 3
        with mf.make(task, num_envs=2, seed=1, **config) as fresh:
            fresh.reset(seed=4)
            np.testing.assert_array_equal(twin._obs, fresh._obs)
    trace(twin, 2)  # usable
    env.close()
    twin.close()


@pytest.mark.parametrize("how", list(COPIERS))
@pytest.mark.parametrize("task, config", CASES)
def test_the_adapter_copies(task, config, how):
    env = mf.pettingzoo_env(task, seed=2, **config)
    twin = COPIERS[how](env)
    assert twin.possible_agents == env.possible_agents and twin.agents == []
    obs_a, _ = env.reset(seed=3)
    obs_b, _ = twin.reset(seed=3)
    for agent in env.possible_agents:
        np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
        assert twin.observation_space(agent) == env.observation_space(agent)
    live = COPIERS[how](env)  # mid-episode: the live agents come along
    assert live.agents == env.agents
    twin.close()
    assert not env.vec_env.closed  # closing a copy leaves the original open
    live.close()
    env.close()


# ------------------------------------------------------ 2. the pettingzoo presets as drop-ins ---


def signature_defaults(function) -> dict:
    return {
        name: p.default
        for name, p in inspect.signature(function).parameters.items()
        if p.default is not inspect.Parameter.empty and name != "render_mode"
    }


@pytest.mark.parametrize("task", ["pursuit", "multiwalker"])
def test_option_names_and_defaults_are_the_pettingzoo_envs(task):
    """Our default config, written in the PettingZoo env's option names, is that env's
    defaults; and that env's options (by its names) give back the same config."""
    pz = registry.task(task).pettingzoo
    to_pz = registry.load(pz.kwargs)
    if task == "pursuit":
        from pettingzoo.sisl.pursuit.pursuit_base import Pursuit as Base
    else:
        from pettingzoo.sisl.multiwalker.multiwalker_base import MultiWalkerEnv as Base
    theirs = signature_defaults(Base.__init__)
    env = mf.pettingzoo_env(task)
    ours = to_pz(env.vec_env.config)
    # pursuit_v5's controller objects (its evaders' policy) are not options of ours.
    assert set(theirs) - set(ours) <= {"evader_controller", "pursuer_controller"}
    theirs = {k: v for k, v in theirs.items() if k in ours}
    assert {k: ours[k] for k in theirs} == theirs and len(theirs) >= 10
    again = mf.pettingzoo_env(task, **theirs)  # their names, aliases included
    assert to_pz(again.vec_env.config) == ours
    env.close()
    again.close()


def test_multiwalker_aliases_are_checked():
    env = mf.pettingzoo_env("multiwalker", terminate_reward=-7.0, shared_reward=False)
    assert env.vec_env.config.drop_reward == -7.0 and env.vec_env.config.local_ratio == 1.0
    env.close()
    with pytest.raises(ValueError, match="terminate_reward or drop_reward"):
        mf.make("multiwalker", terminate_reward=-1.0, drop_reward=-2.0)
    with pytest.raises(TypeError, match="shared_reward must be a bool"):
        mf.make("multiwalker", shared_reward=1)


@pytest.mark.parametrize("task", ["pursuit", "multiwalker"])
def test_frames_have_the_pettingzoo_envs_size(task):
    pz = registry.task(task).pettingzoo
    module = __import__(pz.module, fromlist=["parallel_env"])
    ref = module.parallel_env(render_mode="rgb_array")
    ref.reset(seed=0)
    theirs = ref.render()
    ref.close()
    env = mf.pettingzoo_env(task, render_mode="rgb_array")
    env.reset(seed=0)
    assert env.render().shape == theirs.shape
    env.close()
    with mf.make(task, preset="paper") as paper:  # the paper preset's frames are unchanged
        expected = (256, 256, 3) if task == "pursuit" else (400, 600, 3)
        assert paper.render(0).shape == expected


def test_human_render_mode_opens_a_window_and_warns_without_a_display(monkeypatch):
    pygame = pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # a display that needs no screen
    env = mf.pettingzoo_env(
        "pursuit", render_mode="human", x_size=6, y_size=5, n_pursuers=2, n_evaders=3
    )
    assert env.metadata["render_modes"] == ["human", "rgb_array"]
    env.reset(seed=0)
    env.step({})
    assert env.render() is None
    assert env._window._screen.get_size() == (6 * 30, 5 * 30)
    env.close()
    assert env._window is None

    def no_display(*args, **kwargs):
        raise pygame.error("no available video device")

    monkeypatch.setattr(pygame.display, "set_mode", no_display)
    quiet = mf.pettingzoo_env("pursuit", render_mode="human")
    with pytest.warns(UserWarning, match="no display"):
        quiet.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        quiet.step({})  # warned once: frames are dropped from then on
    quiet.close()


def fallen_episode(env, seed: int):
    """Random actions until some walker is done on its own; the steps around it."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    while env.agents:
        live = list(env.agents)
        step = env.step({a: rng.uniform(-1, 1, 4).astype(np.float32) for a in live})
        if env.agents and len(env.agents) < len(live):
            return live, step
    return None


def test_fallen_walkers_leave_agents_as_in_multiwalker_v9():
    env = mf.pettingzoo_env("multiwalker", terminate_on_fall=False, max_cycles=300)
    for seed in range(20):
        found = fallen_episode(env, seed)
        if found:
            break
    assert found, "no walker fell alone in 20 random episodes"
    live, (obs, rew, term, trunc, infos) = found
    gone = [a for a in live if a not in env.agents]
    assert set(obs) == set(rew) == set(term) == set(trunc) == set(infos) == set(live)
    assert all(term[a] for a in gone) and not any(term[a] for a in env.agents)
    assert not any(trunc.values())
    state = env.vec_env.get_state(0)
    assert [bool(state.fallen[env.possible_agents.index(a)]) for a in gone] == [True] * len(gone)
    # Later steps: nothing for the removed walkers; an action given for one is not played.
    obs, rew, term, trunc, infos = env.step(
        {a: np.ones(4, np.float32) for a in env.possible_agents}
    )
    assert set(rew) == set(live) - set(gone) or not env.agents
    env.close()


def test_pettingzoos_api_tests_pass_with_walkers_leaving():
    from pettingzoo.test import api_test, parallel_api_test

    from madrl_fast.envs.pettingzoo import aec_env

    options = dict(terminate_on_fall=False, max_cycles=120)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # PettingZoo's API complaints fail
        warnings.filterwarnings("ignore", "Agent's m.* observation space value is -?infinity")
        warnings.filterwarnings("ignore", "Environment's m.* state space value is -?infinity")
        parallel_api_test(mf.pettingzoo_env("multiwalker", **options), num_cycles=600)
        api_test(aec_env("multiwalker", **options), num_cycles=600)


def episode_statistics(make, episodes: int, seed0: int) -> tuple[np.ndarray, np.ndarray]:
    """Per episode under uniform random actions: the team return (every reward the parallel
    env hands out, summed) and the share of agent-steps (rewards handed out over 3 x length)."""
    env = make()
    rng = np.random.default_rng(1)
    returns, shares = [], []
    for episode in range(episodes):
        env.reset(seed=seed0 + episode)
        total, handed, length = 0.0, 0, 0
        while env.agents:
            actions = {a: rng.uniform(-1, 1, 4).astype(np.float32) for a in env.agents}
            rewards = env.step(actions)[1]
            total, handed, length = total + sum(rewards.values()), handed + len(rewards), length + 1
        returns.append(total)
        shares.append(handed / (3 * length))
    env.close()
    return np.array(returns), np.array(shares)


def test_episode_statistics_without_terminate_on_fall_match_multiwalker_v9():
    """With ``terminate_on_fall=False`` a fallen walker leaves and stops collecting the shared
    reward.  Measured here (100 cycles; 24 v9 episodes, 60 ours): median team return -2144
    against v9's -2182, agent-step shares 0.891 and 0.874.  Keeping fallen walkers (the vec
    env's rows, which the adapter handed out before) gives a share of 1 and a larger return."""
    multiwalker_v9 = pytest.importorskip("pettingzoo.sisl.multiwalker_v9")
    options = dict(terminate_on_fall=False, max_cycles=100)
    theirs, their_share = episode_statistics(
        lambda: multiwalker_v9.parallel_env(**options), 24, 100
    )
    ours, our_share = episode_statistics(
        lambda: mf.pettingzoo_env("multiwalker", **options), 60, 100
    )
    assert abs(np.median(ours) / np.median(theirs) - 1) < 0.2, (np.median(ours), np.median(theirs))
    assert abs(our_share.mean() - their_share.mean()) < 0.04, (our_share.mean(), their_share.mean())
    assert their_share.mean() < 0.95
    # Every row of the vec env, fallen walkers included, over whole episodes.
    rows = []
    with mf.make("multiwalker", num_envs=8, preset="pettingzoo", **options) as env:
        env.reset(seed=3)
        rng = np.random.default_rng(2)
        while len(rows) < 60:
            info = env.step(rng.uniform(-1, 1, (8, 3, 4)))[4]
            rows += info["episode"]["return"][info["_episode"]].sum(1).tolist()
    assert np.median(rows) / np.median(theirs) > 1.2, (np.median(rows), np.median(theirs))


@pytest.mark.parametrize("task, config", CASES)
def test_every_task_has_a_state(task, config):
    env = mf.pettingzoo_env(task, **config)
    env.reset(seed=0)
    state = env.state()
    assert state.dtype == np.float32 and env.state_space.contains(state)
    if task == "waterworld":
        s = env.vec_env.get_state(0)
        np.testing.assert_allclose(state[:2], s.obstacle, rtol=1e-6)
        n = 2 * env.vec_env.config.n_pursuers
        np.testing.assert_allclose(state[2 : 2 + n], s.pursuer_pos.ravel(), rtol=1e-6)
    if task == "multiant":
        s = env.vec_env.get_state(0)
        np.testing.assert_allclose(state, np.concatenate([s.qpos, s.qvel]), rtol=1e-6)
    env.close()


# ------------------------------------------------------------------- 3. the vector views ---


@pytest.mark.parametrize("task, config", CASES)
def test_gymnasium_view_is_the_vec_env_one_slot_per_agent(task, config):
    view = mf.gymnasium_vector_env(task, num_envs=3, seed=4, **config)
    vec = mf.make(task, num_envs=3, seed=4, **config)
    n, a = 3, vec.num_agents
    assert view.num_envs == n * a and view.single_observation_space == vec.single_observation_space
    assert view.observation_space.shape == (n * a, *vec.single_observation_space.shape)
    obs, info = view.reset(seed=1)
    np.testing.assert_array_equal(obs, vec.reset(seed=1)[0].reshape(n * a, -1).reshape(obs.shape))
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(config["max_cycles"] + 2):
        batch = random_batch(vec, rng)
        flat = batch.reshape(n * a, *batch.shape[2:])
        obs, rew, term, trunc, info = view.step(flat)
        v_obs, v_rew, v_term, v_trunc, v_info = vec.step(batch)
        np.testing.assert_array_equal(obs, v_obs.reshape(obs.shape))
        np.testing.assert_array_equal(rew, v_rew.reshape(-1))
        np.testing.assert_array_equal(term, np.repeat(v_term, a))
        np.testing.assert_array_equal(trunc, np.repeat(v_trunc, a))
        assert not np.shares_memory(obs, vec._obs) or view.copy is False
        if v_info["_final_obs"].any():
            ended += 1
            mask = np.repeat(v_info["_final_obs"], a)
            np.testing.assert_array_equal(info["_final_obs"], mask)
            np.testing.assert_array_equal(
                info["final_obs"][mask],
                v_info["final_obs"][v_info["_final_obs"]].reshape(-1, *obs.shape[1:]),
            )
            assert info["final_info"] == {} and (info["_final_info"] == mask).all()
        else:
            assert info == {}
    assert ended
    view.close()
    vec.close()
    assert vec.closed


def test_gymnasium_view_works_with_gymnasiums_vector_wrappers():
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    view = RecordEpisodeStatistics(mf.gymnasium_vector_env("pursuit", num_envs=2, max_cycles=7))
    view.reset(seed=0)
    for _ in range(7):
        _, _, _, trunc, info = view.step(view.action_space.sample())
    assert trunc.all() and info["_episode"].all() and (info["episode"]["l"] == 7).all()
    view.close()


def test_the_default_preset_is_the_adapters():
    view = mf.gymnasium_vector_env("multiwalker", num_envs=1)
    assert view.vec_env.preset == "pettingzoo"
    assert not view.vec_env.config.max_cycles_terminates  # views: Gymnasium's truncation
    view.close()


def need(module: str) -> None:
    pytest.importorskip(module, reason=f"the clients extra ({module})")


def test_sb3_view_episode_ends_follow_sb3s_conventions():
    need("stable_baselines3")
    venv = mf.sb3_vec_env("pursuit", num_envs=2, max_cycles=6, x_size=8, y_size=8, n_evaders=3)
    a = venv.vec_env.num_agents
    venv.seed(3)
    obs = venv.reset()
    assert obs.shape == (2 * a, *venv.observation_space.shape)
    with mf.make("pursuit", num_envs=2, preset="pettingzoo", max_cycles=6, x_size=8, y_size=8,
                 n_evaders=3) as vec:  # fmt: skip
        np.testing.assert_array_equal(obs, vec.reset(seed=3)[0].reshape(obs.shape))
    for t in range(6):
        obs, rew, dones, infos = venv.step(np.full(2 * a, 4))
        assert rew.shape == dones.shape == (2 * a,) and len(infos) == 2 * a
        if t < 5:
            assert not dones.any() and infos == [{}] * (2 * a)
    assert dones.all()
    for info in infos:
        assert info["TimeLimit.truncated"] is True  # truncated at max_cycles: SB3 bootstraps
        assert info["terminal_observation"].shape == obs.shape[1:]
        assert info["episode"]["l"] == 6 and isinstance(info["episode"]["r"], float)
    assert venv.get_attr("num_agents") == [a] * (2 * a)
    assert venv.env_is_wrapped(object) == [False] * (2 * a)
    assert venv.env_method("check_index", 0, indices=[0]) == [None]
    venv.close()


def test_sb3_ppo_learns_through_sb3_vec_env():
    need("stable_baselines3")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy

    torch.set_num_threads(1)
    venv = mf.sb3_vec_env("multiwalker", num_envs=2, max_cycles=60)
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=256, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=1536)
    assert model.num_timesteps >= 1536 and len(model.ep_info_buffer) > 0  # "episode" infos
    mean, std = evaluate_policy(model, venv, n_eval_episodes=6, warn=False)
    assert np.isfinite(mean) and np.isfinite(std)
    venv.close()


# ------------------------------------------------------------ 4. the tutorial, unchanged ---


@pytest.mark.parametrize("num_cpus", [0, 2])
@pytest.mark.parametrize("task", ["pursuit", "multiwalker"])
def test_the_supersuit_sb3_tutorial_pipeline_runs_unchanged(task, num_cpus):
    need("supersuit")
    need("stable_baselines3")
    import supersuit as ss
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy

    torch.set_num_threads(1)
    env = mf.pettingzoo_env(task, max_cycles=40)
    env.reset(seed=0)
    env = ss.pettingzoo_env_to_vec_env_v1(env)
    env = ss.concat_vec_envs_v1(env, 2, num_cpus=num_cpus, base_class="stable_baselines3")
    model = PPO("MlpPolicy", env, learning_rate=1e-3, batch_size=256, n_steps=128, n_epochs=1)
    model.learn(total_timesteps=2048)
    assert model.num_timesteps >= 2048
    mean, _ = evaluate_policy(model, env, n_eval_episodes=4, warn=False)
    assert np.isfinite(mean)
    env.close()


# ------------------------------------------------------------------------------ 5. RLlib ---

RLLIB_RUN = """
import json, ray
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env
import madrl_fast as mf
register_env("mw", lambda cfg: ParallelPettingZooEnv(mf.pettingzoo_env("multiwalker", **cfg)))
ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
algo = (PPOConfig().environment("mw", env_config={"max_cycles": 25})
        .env_runners(num_env_runners=0, rollout_fragment_length=100)
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda aid, *a, **k: "shared")
        .training(train_batch_size=200, minibatch_size=100, num_epochs=1)).build_algo()
result = algo.train()
algo.stop()
ray.shutdown()
runners = result["env_runners"]
print("RESULT", json.dumps({"steps": int(runners["num_env_steps_sampled"]),
                            "episodes": int(runners["num_episodes"])}))
"""


# With the Ray tests on one xdist worker (tests/test_ray_cluster.py: why).
@pytest.mark.xdist_group("ray")
def test_one_rllib_ppo_iteration_through_parallel_pettingzoo_env():
    """In a subprocess (Ray starts its own services); about 30 s, most of it Ray's start."""
    need("ray")
    path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    environ = {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1",
               "RAY_DISABLE_USAGE_STATS": "1"}  # fmt: skip
    done = subprocess.run([sys.executable, "-c", RLLIB_RUN], capture_output=True, text=True,
                          timeout=300, env=environ, cwd=ROOT)  # fmt: skip
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert done.returncode == 0 and lines, done.stderr[-4000:]
    import json

    result = json.loads(lines[-1][len("RESULT ") :])
    assert result["steps"] >= 200 and result["episodes"] >= 1
