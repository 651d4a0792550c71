"""The fast paths of issue 19 compute what the plain paths compute, and the opt-in options do
what they say: the actor's direct draws against ``dist.sample``/``log_prob``, the heads' tensor
path against the distributions, the linear baseline's kept features, ``cg_subsample`` and the
inverse-CDF sampler."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from madrl_fast.actors import TorchActor
from madrl_fast.algos.base import EnvSpec
from madrl_fast.algos.trpo import TRPOConfig, TRPOLearner
from madrl_fast.baselines import LinearFeatureBaseline
from madrl_fast.schemes import build_scheme_policy, dist_tensors

VECTOR = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
IMAGE = gym.spaces.Box(0.0, 1.0, (7, 7, 2), np.float32)
DISCRETE = gym.spaces.Discrete(5)
BOX = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
CASES = [
    ("shared", "mlp", VECTOR, DISCRETE),
    ("shared", "mlp", VECTOR, BOX),
    ("shared", "cnn", IMAGE, DISCRETE),
    ("shared", "gru", VECTOR, DISCRETE),
    ("concurrent", "mlp", VECTOR, BOX),
    ("centralized", "mlp", VECTOR, DISCRETE),
]


def _obs(space: gym.spaces.Box, envs: int = 5, agents: int = 3) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.uniform(0, 1, (envs, agents, *space.shape)).astype(np.float32)


def _reference_act(actor: TorchActor, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distribution path the actor replaced: sample, then log_prob."""
    with torch.no_grad():
        if actor.recurrent:
            if actor.state is None:
                actor.reset_carry(obs.shape[0], obs.shape[1])
            dist, actor.state = actor.policy.step(
                torch.as_tensor(obs),
                torch.from_numpy(actor.prev_action),
                actor.state,
                torch.from_numpy(actor.pending_reset),
            )
        else:
            dist = actor.policy(torch.as_tensor(obs))
        actions = dist.sample()
        log_probs = dist.log_prob(actions)
    if actor.recurrent:
        actor.prev_action[:] = actions.numpy()
        actor.pending_reset[:] = False
    return actions.numpy().astype(actor.dtype), log_probs.numpy()


@pytest.mark.parametrize("scheme, kind, obs_space, action_space", CASES)
def test_the_actor_draws_what_the_distribution_would(scheme, kind, obs_space, action_space):
    torch.manual_seed(0)
    policy = build_scheme_policy(scheme, kind, obs_space, action_space, 3, (8,))
    obs = _obs(obs_space)
    fast, plain = TorchActor(policy, action_space), TorchActor(policy, action_space)
    torch.manual_seed(1)
    want = [_reference_act(plain, obs) for _ in range(4)]
    want_rng = torch.get_rng_state()
    torch.manual_seed(1)
    got = [fast.act(obs) for _ in range(4)]
    assert torch.equal(torch.get_rng_state(), want_rng)  # the same draws were consumed
    for (a, lp), (a_ref, lp_ref) in zip(got, want, strict=True):
        assert a.dtype == a_ref.dtype and np.array_equal(a, a_ref)
        assert np.array_equal(lp, lp_ref)


@pytest.mark.parametrize("kind, obs_space, action_space", [c[1:] for c in CASES[:3]])
def test_the_tensor_path_equals_the_distribution(kind, obs_space, action_space):
    torch.manual_seed(0)
    policy = build_scheme_policy("shared", kind, obs_space, action_space, 3, (8,))
    obs = torch.from_numpy(_obs(obs_space))
    assert policy.has_dist_tensors
    with torch.no_grad():
        direct, via = policy.dist_tensors(obs), dist_tensors(policy(obs))
    assert len(direct) == len(via)
    assert all(torch.equal(a, b) for a, b in zip(direct, via, strict=True))


def test_the_inverse_cdf_sampler_follows_the_probabilities():
    torch.manual_seed(0)
    policy = build_scheme_policy("shared", "mlp", VECTOR, DISCRETE, 1, (8,))
    with torch.no_grad():
        policy.base.head.logits.bias.copy_(torch.tensor([2.0, 1.0, 0.0, -1.0, -3.0]))
        policy.base.head.logits.weight.zero_()
    obs = np.zeros((20000, 1, 6), np.float32)
    actor = TorchActor(policy, DISCRETE, sampler="inverse_cdf")
    actions, log_probs = actor.act(obs)
    probs = torch.softmax(torch.tensor([2.0, 1.0, 0.0, -1.0, -3.0]), 0).numpy()
    counts = np.bincount(actions.ravel(), minlength=5) / actions.size
    assert np.abs(counts - probs).max() < 0.02
    assert np.allclose(log_probs, np.log(probs)[actions], atol=1e-5)
    with pytest.raises(ValueError, match="sampler"):
        TorchActor(policy, DISCRETE, sampler="gumbel")


def test_kept_features_give_the_same_fit():
    rng = np.random.default_rng(0)
    obs, t = rng.normal(size=(50, 4)).astype(np.float32), rng.integers(0, 30, 50)
    returns = rng.normal(size=50)
    plain, kept = LinearFeatureBaseline(), LinearFeatureBaseline()
    for _ in range(2):
        assert np.array_equal(plain.predict(obs, t), kept.predict(obs, t, keep_features=True))
        assert plain.fit(obs, t, returns) == kept.fit(obs, t, returns)
        assert np.array_equal(plain.coeffs, kept.coeffs)
    # features kept for other arrays are not used
    kept.predict(obs, t, keep_features=True)
    other = obs + 1.0
    plain.fit(other, t, returns)
    kept.fit(other, t, returns)
    assert np.array_equal(plain.coeffs, kept.coeffs)


def _learner(**options) -> TRPOLearner:
    torch.manual_seed(0)
    spec = EnvSpec(VECTOR, DISCRETE, 2)
    return TRPOLearner(TRPOConfig(hidden=(8,), batch_size=40, **options), spec, seed=1)


def test_cg_subsample_draws_sorted_rows_from_its_own_generator():
    learner = _learner(cg_subsample=0.25)
    batch = torch.arange(40.0)[:, None, None].expand(40, 2, 6)
    rng_before = torch.get_rng_state()
    rows = learner._subsample_rows(batch, 0.25)[:, 0, 0]
    assert torch.equal(torch.get_rng_state(), rng_before)  # the actions' generator untouched
    assert len(rows) == 10 and torch.equal(rows, rows.sort().values)
    assert len(set(rows.tolist())) == 10
    # a restored learner draws what the original draws next
    copy = _learner(cg_subsample=0.25)
    copy.load_state_dict(learner.state_dict())
    assert torch.equal(learner._subsample_rows(batch, 0.25), copy._subsample_rows(batch, 0.25))
    assert "cg_subsample_generator" not in _learner().state_dict()  # defaults: as before


def test_cg_subsample_is_checked():
    with pytest.raises(ValueError, match="cg_subsample"):
        TRPOConfig(cg_subsample=0.0)
    with pytest.raises(ValueError, match="cg_subsample"):
        TRPOConfig(cg_subsample=0.5, scheme="concurrent")
    with pytest.raises(ValueError, match="sampler"):
        TRPOConfig(sampler="gumbel")


def test_a_run_with_cg_subsample_trains_and_differs_from_the_default(tmp_path, capsys):
    from madrl_fast import train
    from madrl_fast.nets import flat_params
    from madrl_fast.runner import RunConfig
    from madrl_fast.runner.metrics import read_metrics

    def run(name: str, **options) -> np.ndarray:
        config = RunConfig(
            env_options=dict(
                x_size=6, y_size=6, n_pursuers=2, n_evaders=2, max_cycles=5, obs_range=3
            ),
            num_envs=3,
            iterations=2,
            eval_episodes=1,
            progress="off",
            seed=2,
            run_dir=str(tmp_path / name),
        )
        train.train(config, TRPOConfig(batch_size=48, hidden=(8,), **options))
        rows = read_metrics(tmp_path / name / "metrics.csv")
        assert any(r["line_search"] == "accepted" for r in rows)
        return flat_params(train.load_run(tmp_path / name)["policy"]).numpy()

    default, subsampled = run("default"), run("sub", cg_subsample=0.5)
    capsys.readouterr()
    assert not np.array_equal(default, subsampled)
