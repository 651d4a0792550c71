"""The curriculum's lesson parsing and Dirichlet schedule (spec 5.7, paper Algorithm 2)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from madrl_fast.curriculum import DirichletSchedule, lesson_name, parse_lessons


def test_parse_range_and_lists():
    assert parse_lessons("n_walkers=2:4") == [{"n_walkers": 2}, {"n_walkers": 3}, {"n_walkers": 4}]
    pairs = parse_lessons("n_pursuers=4,6; n_evaders=15,30")
    assert pairs == [{"n_pursuers": 4, "n_evaders": 15}, {"n_pursuers": 6, "n_evaders": 30}]
    assert parse_lessons("n_legs=3,5 ") == [{"n_legs": 3}, {"n_legs": 5}]
    assert lesson_name(pairs[1]) == "n_pursuers=6,n_evaders=30"


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "expected KEY=VALUES"),
        ("n_walkers", "not KEY=VALUES"),
        ("n_walkers=4:2", "integer range"),
        ("n_walkers=a,b", "integer range"),
        ("n_walkers=3", "at least 2 lessons"),
        ("n_walkers=2:3 n_walkers=4:5", "given twice"),
        ("n_pursuers=4,6 n_evaders=1,2,3", "as many values"),
        ("n_walkers=2,2", "repeat"),
    ],
)
def test_parse_errors_name_the_problem(text, message):
    with pytest.raises(ValueError, match=message):
        parse_lessons(text)


def test_starts_with_the_big_weight_on_the_first_lesson():
    s = DirichletSchedule(5, 10.0, 20.0, seed=0)
    assert s.alpha.tolist() == [5, 1, 1, 1, 1]
    assert s.current == 0
    assert s.probabilities() == pytest.approx([5 / 9] + [1 / 9] * 4)


def test_sampled_lessons_follow_the_dirichlet_mean():
    # One draw's marginal is alpha / sum(alpha); 20 000 draws put each frequency within
    # about 4 standard errors of it.
    s = DirichletSchedule(4, 10.0, 20.0, seed=3)
    s.alpha = np.array([1.0, 4.0, 1.0, 2.0])
    n = 20_000
    counts = np.bincount([s.sample() for _ in range(n)], minlength=4)
    p = s.probabilities()
    se = np.sqrt(p * (1 - p) / n)
    assert np.all(np.abs(counts / n - p) < 4 * se), (counts / n, p)


def test_big_weight_shifts_circularly_on_a_scripted_score_sequence():
    s = DirichletSchedule(3, lesson_threshold=10.0, stop_threshold=1e9, seed=0)
    script = [
        (0, 5.0, False, 0),  # lesson 0 below the threshold: stay
        (0, 25.0, True, 1),  # running mean (5 + 25) / 2 = 15 > 10: move to lesson 1
        (1, 11.0, True, 2),
        (2, 9.0, False, 2),
        (2, 30.0, True, 0),  # past the last lesson: wraps to the first
    ]
    for lesson, score, shifted, current in script:
        s.record(lesson, score)
        assert s.end_round() is shifted
        assert s.current == current
        assert sorted(s.alpha.tolist()) == [1, 1, 3]  # a shift, never a reweighting
    assert s.shifts == 3 and s.rounds == 5


def test_a_score_of_another_lesson_does_not_move_the_big_weight():
    s = DirichletSchedule(3, 10.0, 1e9, seed=0)
    s.record(2, 100.0)
    assert not s.end_round()
    assert s.current == 0


def test_stop_rule_uses_the_current_minimum_and_ref_rule_never_stops():
    ours = DirichletSchedule(2, 10.0, 20.0, seed=0)
    ref = DirichletSchedule(2, 10.0, 20.0, seed=0, ref_running_min=True)
    assert not ours.finished and not ref.finished  # no round yet
    rounds = [(0, 30.0), (1, 5.0), (1, 55.0)]  # lesson 1: mean 5, then (5 + 55) / 2 = 30
    for lesson, score in rounds:
        for s in (ours, ref):
            s.record(lesson, score)
            s.end_round()
    assert ours.scores().tolist() == [30.0, 30.0]
    assert ours.finished  # current minimum 30 > 20
    assert not ref.finished  # REF's running minimum saw -inf (lesson 1 unvisited) and 5
    assert ref.running_min == -math.inf


def test_unvisited_lessons_block_the_stop():
    s = DirichletSchedule(3, 10.0, 20.0, seed=0)
    s.record(0, 100.0)
    s.record(1, 100.0)
    s.end_round()
    assert s.scores()[2] == -np.inf
    assert not s.finished


def test_state_round_trip_continues_exactly():
    s = DirichletSchedule(4, 10.0, 20.0, seed=11)
    for lesson in (0, 0, 1):
        s.sample()
        s.record(lesson, 12.0)
        s.end_round()
    state = copy.deepcopy(s.state_dict())
    expected = [s.sample() for _ in range(50)]
    restored = DirichletSchedule(4, 10.0, 20.0, seed=999)
    restored.load_state_dict(state)
    assert [restored.sample() for _ in range(50)] == expected
    assert restored.alpha.tolist() == s.alpha.tolist() and restored.shifts == s.shifts
    assert restored.scores().tolist() == pytest.approx(s.scores().tolist())
    with pytest.raises(ValueError, match="has 4 lessons, this curriculum 3"):
        DirichletSchedule(3, 10.0, 20.0, seed=0).load_state_dict(state)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(n_lessons=1), "n_lessons"),
        (dict(n_lessons=True), "n_lessons"),
        (dict(lesson_threshold=math.nan), "lesson_threshold"),
    ],
)
def test_bad_schedule_arguments(kwargs, message):
    args = dict(n_lessons=3, lesson_threshold=1.0, stop_threshold=2.0, seed=0) | kwargs
    with pytest.raises(ValueError, match=message):
        DirichletSchedule(**args)


def test_record_rejects_bad_lessons_and_scores():
    s = DirichletSchedule(3, 1.0, 2.0, seed=0)
    with pytest.raises(ValueError, match="lesson"):
        s.record(3, 1.0)
    with pytest.raises(ValueError, match="score"):
        s.record(0, math.inf)


# -- the trial evaluation (sources.curriculum): split into groups, the same score ---------------


def _policy_actor(env, kind="mlp"):
    from madrl_fast.actors import TorchActor
    from madrl_fast.schemes import build_scheme_policy

    torch.manual_seed(3)
    policy = build_scheme_policy(
        "shared", kind, env.single_observation_space, env.single_action_space, env.num_agents, (8,)
    )
    return TorchActor(policy, env.single_action_space, "stochastic")


class _CountedSteps:
    """A vector env that counts its step calls (to see that a finished group stops)."""

    def __init__(self, env):
        self.env, self.num_envs, self.steps = env, env.num_envs, 0

    def reset(self, seed=None):
        return self.env.reset(seed=seed)

    def step(self, actions):
        self.steps += 1
        return self.env.step(actions)


@pytest.mark.parametrize(
    "task, options, kind, episodes",
    [
        ("multiwalker", dict(n_walkers=3), "mlp", 10),
        ("multiwalker", dict(n_walkers=2), "gru", 14),  # recurrent carry; 2 episodes an env
        ("pursuit", dict(n_pursuers=3, n_evaders=4, max_cycles=40), "mlp", 9),
    ],
)
def test_grouped_evaluation_scores_exactly_as_one_wide_env(task, options, kind, episodes):
    import madrl_fast as mf
    from madrl_fast.sources.curriculum import eval_groups, evaluate_score

    n = min(episodes, 8)
    wide = mf.make(task, num_envs=n, seed=11, **options)
    actor = _policy_actor(wide, kind)
    torch.manual_seed(5)
    reference = evaluate_score(wide, actor, episodes, seed=7)
    parts = eval_groups(n, 3)
    assert [size for _, size in parts] == [3, 2, 3] and parts[1][0] == 3
    groups = [
        _CountedSteps(mf.make(task, num_envs=size, seed=11, first_env=lo, **options))
        for lo, size in parts
    ]
    torch.manual_seed(5)
    assert evaluate_score(groups, actor, episodes, seed=7) == reference
    if task == "multiwalker":  # episodes end at falls: the groups finish at different steps
        assert len({g.steps for g in groups}) > 1
    # Guard: groups without first_env replay env 0's streams, and score otherwise.
    clones = [mf.make(task, num_envs=size, seed=11, **options) for _, size in parts]
    torch.manual_seed(5)
    assert evaluate_score(clones, actor, episodes, seed=7) != reference
    for env in [wide, *(g.env for g in groups), *clones]:
        env.close()


def test_eval_groups_split_evenly_and_never_empty():
    from madrl_fast.sources.curriculum import eval_groups

    assert eval_groups(20, 4) == [(0, 5), (5, 5), (10, 5), (15, 5)]
    assert eval_groups(3, 4) == [(0, 1), (1, 1), (2, 1)]
    assert eval_groups(7, 1) == [(0, 7)]
    assert sum(size for _, size in eval_groups(64, 4)) == 64
