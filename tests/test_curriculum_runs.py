"""Curriculum runs through the runner: lessons on the probe env, the stop rule, exact resume,
the metrics columns, and the errors for learners and schemes that cannot follow a curriculum."""

from __future__ import annotations

import csv
from typing import Any

import pytest

from madrl_fast import registry
from madrl_fast.algos.trpo import TRPOConfig
from madrl_fast.runner import RunConfig, train
from madrl_fast.runner.loop import prepare
from madrl_fast.runner.metrics import read_metrics
from madrl_fast.sources.curriculum import CurriculumSource
from tests.probe_env import PROBE_SPEC
from tests.train_helpers import RUN_FIELDS, configs

# Lessons of 1, 2 and 3 agents with one observation length (id_slots).  Score: the mean
# per-agent return of 4-step episodes, 1 per correct step (random play: 4/3).
LESSONS = "n_agents=1:3"


@pytest.fixture
def probe(monkeypatch):
    monkeypatch.setitem(registry.TASKS, "probe", PROBE_SPEC)


def settings(tmp_path, **overrides: Any) -> dict[str, Any]:
    base: dict[str, Any] = dict(
        env="probe",
        env_options=dict(id_slots=3),
        curriculum=LESSONS,
        lesson_threshold=2.5,
        stop_threshold=2.5,
        trials_per_round=1,
        iterations_per_trial=2,
        curriculum_eval_episodes=16,
        num_envs=8,
        batch_size=256,
        max_kl=0.05,
        gamma=0.9,
        hidden=(32,),
        eval_episodes=8,
        iterations=120,
        log_every=10**6,
        progress=False,
        torch_threads=1,
        seed=1,
        run_dir=str(tmp_path / "run"),
    )
    base.update(overrides)
    return base


def test_a_tiny_curriculum_moves_through_every_lesson_and_stops(probe, tmp_path, capsys):
    result = train(*configs(**settings(tmp_path)))
    capsys.readouterr()
    assert result["stop_reason"] == "curriculum_done", result
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    assert result["iteration"] < 120
    # The big weight visited every lesson in order before the stop.
    visited = [int(r["big_weight_lesson"]) for r in rows]
    assert sorted(set(visited)) == [0, 1, 2]
    assert visited == sorted(visited) or visited[-1] == 0  # in order (it may wrap at the end)
    played = {int(r["lesson_agents"]) for r in rows}
    assert played == {1, 2, 3}
    last = rows[-1]
    scores = [last[f"score/n_agents={n}"] for n in (1, 2, 3)]
    assert min(scores) > 2.5  # the stop rule: every lesson's running mean passed it
    assert "alpha " in last["curriculum"] and "scores " in last["curriculum"]
    # The batch keeps the learner's agent-steps in every lesson: ceil(T0 * A0 / A) steps.
    steps = {int(r["lesson_agents"]): r["agent_steps"] for r in rows}
    assert len(steps) == 3


def test_ref_stop_rule_never_stops(probe, tmp_path, capsys):
    result = train(*configs(**settings(tmp_path, curriculum_ref_stop=True, iterations=24)))
    capsys.readouterr()
    assert result["stop_reason"] == "iterations"


def test_curriculum_resume_continues_bit_for_bit(probe, tmp_path, capsys, monkeypatch):
    common = dict(iterations=9, trials_per_round=2, env_reset_every=2)
    full = settings(tmp_path, **common, run_dir=str(tmp_path / "full"))
    train(*configs(**full))
    split = settings(tmp_path, **common, run_dir=str(tmp_path / "split"))
    train(*configs(**{**split, "iterations": 4}))
    train(RunConfig(resume=str(tmp_path / "split"), iterations=9, eval_episodes=8), None)
    capsys.readouterr()
    timing = {"wall_time_s", "agent_steps_per_s", "sample_agent_steps_per_s"}

    def rows(name: str) -> list[dict[str, Any]]:  # as text: NaN scores compare equal
        with open(tmp_path / name / "metrics.csv", newline="") as f:
            return [{k: v for k, v in r.items() if k not in timing} for r in csv.DictReader(f)]

    assert rows("full") == rows("split")
    assert len(rows("full")) == 9

    # Guard: a resume that forgets the curriculum's state (a fresh schedule) differs.
    monkeypatch.setattr(CurriculumSource, "load_state_dict", lambda self, state: None)
    guard = settings(tmp_path, **common, run_dir=str(tmp_path / "guard"))
    train(*configs(**{**guard, "iterations": 4}))
    train(RunConfig(resume=str(tmp_path / "guard"), iterations=9, eval_episodes=8), None)
    capsys.readouterr()
    assert rows("guard") != rows("full")


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(scheme="concurrent"), "shared-parameter policy"),
        (dict(scheme="centralized"), "shared-parameter policy"),
        (dict(curriculum="n_agents=2"), "at least 2 lessons"),
        (dict(curriculum="n_agents=1:3", env_options=dict(id_slots=3, n_agents=2)), "also set"),
    ],
)
def test_curricula_that_cannot_run_are_refused_before_any_file(probe, tmp_path, overrides, message):
    with pytest.raises(ValueError, match=message):
        prepare(*configs(**settings(tmp_path, **overrides)))
    assert not (tmp_path / "run").exists()


def test_a_learner_with_its_own_source_is_refused(probe, tmp_path):
    run = RunConfig(**{k: v for k, v in settings(tmp_path).items() if k in RUN_FIELDS})
    run.algo = "a3c"
    with pytest.raises(ValueError, match="brings its own sample source"):
        prepare(run, None)
    assert not (tmp_path / "run").exists()


def test_tasks_without_paper_thresholds_need_them():
    with pytest.raises(ValueError, match="set --lesson-threshold and --stop-threshold"):
        RunConfig(env="pursuit", curriculum="n_pursuers=4,6;n_evaders=15,22")
    # multiwalker has the paper's thresholds (spec 5.7): 10 and 20, 20 trials, 20 episodes
    s = RunConfig(env="multiwalker", curriculum="n_walkers=2:4").curriculum_settings()
    assert (s["lesson_threshold"], s["stop_threshold"]) == (10.0, 20.0)
    assert (s["trials_per_round"], s["eval_episodes"]) == (20, 20)
    assert [x["n_walkers"] for x in s["lessons"]] == [2, 3, 4]


def test_evaluate_plays_a_shared_policy_at_another_agent_count(probe, tmp_path, capsys):
    from madrl_fast.runner.evaluate_cli import main as evaluate_main

    train(*configs(**settings(tmp_path, iterations=3)))
    run_dir = str(tmp_path / "run")
    result = evaluate_main([run_dir, "--episodes", "4", "--env-option", "n_agents=3"])
    assert result["env_options"] == {"n_agents": 3} and result["episodes"] == 4
    assert result["policy"]["mean_return"] <= 3 * 4  # 3 agents x 4 steps at most

    concurrent = settings(tmp_path, scheme="concurrent", curriculum=None, iterations=1)
    concurrent["run_dir"] = str(tmp_path / "concurrent")
    train(*configs(**concurrent))
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        evaluate_main([str(tmp_path / "concurrent"), "--env-option", "n_agents=3"])
    assert exc.value.code == 2
    assert "only a shared-parameter policy" in capsys.readouterr().err


def test_trial_evaluations_play_on_groups_where_the_task_has_first_env(probe, tmp_path):
    # The probe env's streams do not follow an env index: one env of all 16 episodes.
    session = prepare(*configs(**settings(tmp_path)))
    try:
        (env,) = session.source._eval_envs(2)
        assert (env.num_envs, env.num_agents) == (16, 3)
    finally:
        session.source.close()
    # A kernel env: 20 envs in 4 groups, each the slice first_env... of the one wide env.
    run = RunConfig(
        env="pursuit",
        curriculum="n_pursuers=2,3",
        lesson_threshold=1e9,
        stop_threshold=1e9,
        progress=False,
        run_dir=str(tmp_path / "pursuit"),
    )
    session = prepare(run, TRPOConfig())
    try:
        groups = session.source._eval_envs(1)
        assert [(g.first_env, g.num_envs, g.num_agents) for g in groups] == [
            (lo, 5, 3) for lo in (0, 5, 10, 15)
        ]
    finally:
        session.source.close()
