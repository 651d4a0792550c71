"""PS-TRPO trainer and evaluation: learning on a tiny Pursuit, exact resume, atomic checkpoints,
the time budget, the generated CLI and the evaluation JSON."""

from __future__ import annotations

import json
import math
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from madrl_fast import train
from madrl_fast.actors import TorchActor
from madrl_fast.algos.trpo import TRPOConfig
from madrl_fast.evaluate import evaluate_policy
from madrl_fast.nets import flat_params
from madrl_fast.runner import RunConfig, files
from madrl_fast.runner.evaluate_cli import main as evaluate_main
from madrl_fast.runner.metrics import read_metrics
from madrl_fast.sources.local import LocalSource
from madrl_fast.train import parse_args
from tests.train_helpers import assert_same_state, configs

# 8x8 map, 3 pursuers, 8 evaders caught by 2 pursuers on their cell, 50-step episodes.
LEARNING_ENV = dict(
    x_size=8, y_size=8, n_pursuers=3, n_evaders=8, max_cycles=50, obs_range=5,
    surround=False, n_catch=2,
)  # fmt: skip
# Even smaller, with 5-step episodes so that rollouts and replays cross episode ends.
TINY_ENV = dict(x_size=6, y_size=6, n_pursuers=2, n_evaders=2, max_cycles=5, obs_range=3)
TINY_WATERWORLD = dict(n_pursuers=2, n_evaders=2, n_poison=2, n_coop=1, n_sensors=4, max_cycles=5)
TIMING_COLUMNS = {"wall_time_s", "agent_steps_per_s", "sample_agent_steps_per_s"}


def tiny_config(run_dir: Path, **overrides: Any) -> tuple[RunConfig, TRPOConfig]:
    settings: dict[str, Any] = dict(
        env_options=dict(TINY_ENV),
        num_envs=3,
        batch_size=3 * 2 * 4,  # T = 4 steps
        iterations=3,
        hidden=(16,),
        eval_episodes=3,
        log_every=1000,
        progress=False,
        torch_threads=1,
        run_dir=str(run_dir),
    )
    settings.update(overrides)
    return configs(**settings)


def resume(run_dir: Path, **control: Any) -> tuple[RunConfig, None]:
    return RunConfig(resume=str(run_dir), **control), None


def run_quiet(
    config: tuple[RunConfig, TRPOConfig | None], capsys: pytest.CaptureFixture
) -> dict[str, Any]:
    result = train.train(*config)
    capsys.readouterr()
    return result


# ------------------------------------------------------------------------------------------------
# learning


@pytest.mark.parametrize("seed", [0, 1])
def test_ps_trpo_improves_global_return_on_tiny_pursuit(tmp_path, capsys, seed):
    # T = 2400 / (16 * 3) = 50 = max_cycles: every iteration completes about 16 episodes.
    run, learner = configs(
        env_options=dict(LEARNING_ENV),
        num_envs=16,
        batch_size=2400,
        iterations=20,
        seed=seed,
        eval_episodes=48,
        log_every=1000,
        run_dir=str(tmp_path / "run"),
    )
    result = run_quiet((run, learner), capsys)
    rows = read_metrics(tmp_path / "run" / "metrics.csv")
    assert [r["iteration"] for r in rows] == list(range(1, 21))
    assert [r["agent_steps"] for r in rows] == [2400 * i for i in range(1, 21)]
    assert result["agent_steps"] == 20 * 2400
    assert rows[0]["episodes"] >= 16
    # Training episodes are noisy (about 16 per iteration): compare three iterations' means.
    first = np.mean([r["global_return"] for r in rows[:3]])
    last = np.mean([r["global_return"] for r in rows[-3:]])
    assert last > first + 1.0, [round(r["global_return"], 2) for r in rows]
    assert all(r["kl"] <= learner.max_kl * 1.0001 for r in rows)
    # The trained policy also beats the random one in the final evaluation.
    assert result["eval"]["mean_return"] > result["eval"]["random"]["mean_return"]


# ------------------------------------------------------------------------------------------------
# exact resume


def _final_state(run_dir: Path) -> tuple[torch.Tensor, dict, list[dict]]:
    run = train.load_run(run_dir)
    rows = read_metrics(run_dir / "metrics.csv")
    # NaN (no episode completed) compares unequal to itself: map it to None.
    rows = [
        {k: None if v != v else v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows
    ]
    return flat_params(run["policy"]), run["checkpoint"]["learner"]["baseline"], rows


@pytest.mark.parametrize(
    "env, baseline, killed_after, scheme, policy",
    [
        ("pursuit", "linear", 1, "shared", "mlp"),  # mid reset period: the env is replayed
        ("pursuit", "linear", 2, "shared", "mlp"),  # resumes on a seeded reset
        ("pursuit", "mlp", 1, "shared", "mlp"),  # the MLP baseline's optimiser and shuffling
        ("waterworld", "linear", 1, "shared", "mlp"),  # Box actions in the replay log
        ("pursuit", "linear", 1, "concurrent", "mlp"),  # per-agent weights and baselines
        ("pursuit", "mlp", 1, "concurrent", "mlp"),
        ("pursuit", "linear", 1, "centralized", "mlp"),
        ("waterworld", "linear", 1, "centralized", "mlp"),
        ("pursuit", "linear", 1, "shared", "gru"),  # the hidden state carried over the kill
        ("pursuit", "linear", 2, "shared", "gru"),
        ("waterworld", "linear", 1, "concurrent", "gru"),
    ],
)
def test_resume_continues_bit_for_bit(
    tmp_path, capsys, env, baseline, killed_after, scheme, policy
):
    options = dict(TINY_ENV) if env == "pursuit" else dict(TINY_WATERWORLD)
    common = dict(env=env, env_options=options, baseline=baseline, env_reset_every=2, seed=3)
    common |= dict(scheme=scheme, policy=policy)
    run_quiet(tiny_config(tmp_path / "full", **common), capsys)
    run_quiet(tiny_config(tmp_path / "split", iterations=killed_after, **common), capsys)
    resumed = run_quiet(resume(tmp_path / "split", iterations=3, eval_episodes=3), capsys)
    assert resumed["iteration"] == 3

    params_full, baseline_full, rows_full = _final_state(tmp_path / "full")
    params_split, baseline_split, rows_split = _final_state(tmp_path / "split")
    assert torch.equal(params_full, params_split)
    assert_same_state(baseline_full, baseline_split)
    assert rows_full == rows_split
    eval_full = json.loads((tmp_path / "full" / "eval.json").read_text())
    eval_split = json.loads((tmp_path / "split" / "eval.json").read_text())
    assert eval_full["returns"] == eval_split["returns"]


def test_resume_differs_without_the_replay(tmp_path, capsys, monkeypatch):
    # Guards the test above: skipping the replay (fresh reset instead) must change the result.
    common = dict(env_reset_every=3, seed=3)
    run_quiet(tiny_config(tmp_path / "full", **common), capsys)
    run_quiet(tiny_config(tmp_path / "split", iterations=1, **common), capsys)
    monkeypatch.setattr(
        LocalSource, "_replay", lambda self, seed, actions: self.env.reset(seed=seed + 1)[0]
    )
    run_quiet(resume(tmp_path / "split", iterations=3), capsys)
    assert not torch.equal(_final_state(tmp_path / "full")[0], _final_state(tmp_path / "split")[0])


def test_gru_resume_differs_without_the_carried_state(tmp_path, capsys, monkeypatch):
    # Guards the GRU resume cases: the hidden state carried across the kill matters.
    common = dict(env_reset_every=3, seed=3, policy="gru")
    run_quiet(tiny_config(tmp_path / "full", **common), capsys)
    run_quiet(tiny_config(tmp_path / "split", iterations=1, **common), capsys)
    # The resumed actor starts from a fresh carry (zero state, every episode "starting").
    monkeypatch.setattr(TorchActor, "load_carry_state", lambda self, carry: None)
    run_quiet(resume(tmp_path / "split", iterations=3), capsys)
    assert not torch.equal(_final_state(tmp_path / "full")[0], _final_state(tmp_path / "split")[0])


def test_fresh_run_refuses_an_existing_run_dir(tmp_path, capsys):
    run_quiet(tiny_config(tmp_path / "run", iterations=1), capsys)
    with pytest.raises(FileExistsError, match="resume"):
        train.train(*tiny_config(tmp_path / "run", iterations=1))


# ------------------------------------------------------------------------------------------------
# checkpoints


def test_checkpoint_is_complete_and_leaves_no_temp_files(tmp_path, capsys):
    run_quiet(tiny_config(tmp_path / "run", iterations=2), capsys)
    checkpoint = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert checkpoint["runner"]["iteration"] == 2
    assert checkpoint["runner"]["agent_steps"] == 2 * 24
    assert {"policy", "baseline"} <= set(checkpoint["learner"])
    assert {"action_log", "time_offset", "actor_carry"} <= set(checkpoint["source"])
    assert "torch_rng" in checkpoint
    names = sorted(p.name for p in (tmp_path / "run").iterdir())
    assert names == [
        "checkpoint.pt",
        "config.json",
        "eval.json",
        "learning_curve.png",
        "metrics.csv",
        "tensorboard",
    ]


def test_failed_checkpoint_write_keeps_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    files.save_checkpoint(path, {"iteration": 1, "w": torch.arange(1000)})
    before = path.read_bytes()

    def broken_save(obj: Any, f: Any) -> None:
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(files.torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        files.save_checkpoint(path, {"iteration": 2})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


# ------------------------------------------------------------------------------------------------
# time budget


def test_time_budget_stops_early_and_still_evaluates(tmp_path, capsys):
    run_dir = tmp_path / "run"
    argv = ["--run-dir", str(run_dir), "--iterations", "1000000", "--num-envs", "3"]
    argv += ["--batch-size", "24", "--hidden", "16", "--eval-episodes", "3"]
    argv += ["--time-budget-minutes", str(1.5 / 60), "--log-every", "1000000"]
    argv += [f"--env-option={k}={v}" for k, v in TINY_ENV.items()]
    result = train.main(argv)
    capsys.readouterr()
    assert result["stop_reason"] == "time_budget"
    assert 1 <= result["iteration"] < 1000000
    saved = json.loads((run_dir / "eval.json").read_text())
    assert saved["stop_reason"] == "time_budget"
    assert saved["iteration"] == result["iteration"] and saved["episodes"] == 3
    checkpoint = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert checkpoint["runner"]["iteration"] == result["iteration"]
    assert len(read_metrics(run_dir / "metrics.csv")) == result["iteration"]
    assert (run_dir / "learning_curve.png").stat().st_size > 0  # also on a budget stop


# ------------------------------------------------------------------------------------------------
# command line


def test_cli_flags_map_onto_the_config(tmp_path):
    run, config = parse_args(
        [
            "--env", "waterworld", "--num-envs", "4", "--seed", "7", "--baseline", "mlp",
            "--env-option", "n_pursuers=3", "--env-option", "sensor_range=0.3",
            "--env-option", "random_obstacle=False", "--env-option", "map_kind=complex",
            "--env-option", "n_pursuers=5", "--hidden", "32", "16", "--bootstrap-truncation",
            "--reward", "global", "--time-budget-minutes", "0.5", "--max-kl", "0.02",
        ]
    )  # fmt: skip
    assert run.env == "waterworld" and run.num_envs == 4 and run.seed == 7
    assert run.env_options == {
        "n_pursuers": 5,  # repeated key: the last wins
        "sensor_range": 0.3,
        "random_obstacle": False,
        "map_kind": "complex",  # not a Python literal: kept as a string
    }
    assert config.hidden == (32, 16) and config.bootstrap_truncation is True
    assert run.reward == "global" and config.baseline == "mlp"
    assert run.time_budget_minutes == 0.5 and config.max_kl == 0.02
    assert parse_args([]) == (RunConfig(), TRPOConfig())
    help_text = " ".join(train.build_parser().format_help().split())
    assert "--env-option KEY=VALUE" in help_text and "--no-bootstrap-truncation" in help_text
    assert "Agent-steps per iteration (paper 24000)" in help_text  # the field's docstring
    assert "run options:" in help_text and "trpo options (with --algo trpo):" in help_text
    resumed, learner = parse_args(["--resume", str(tmp_path), "--iterations", "9"])
    assert resumed.iterations == 9 and learner is None
    assert parse_args(["--resume", str(tmp_path), "--torch-threads", "2"])[0].torch_threads == 2


@pytest.mark.parametrize(
    "argv",
    [
        ["--env-option", "x_size"],  # no '='
        ["--env-option", "=3"],
        ["--reward", "team"],
        ["--scheme", "pooled"],
        ["--num-envs", "0"],
        ["--resume", "somewhere", "--gamma", "0.9"],  # learning settings are fixed on resume
    ],
)
def test_cli_rejects_bad_arguments(argv, capsys):
    with pytest.raises(SystemExit):
        parse_args(argv)
    assert "error" in capsys.readouterr().err


def test_run_writes_tensorboard_events_and_learning_curve(tmp_path, capsys):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = tmp_path / "run"
    run_quiet(tiny_config(run_dir, iterations=3), capsys)
    events = EventAccumulator(str(run_dir / "tensorboard"))
    events.Reload()
    tags = events.Tags()["scalars"]
    assert {"train/agent_steps_per_s", "train/kl", "eval/policy_mean_return"} <= set(tags)
    assert [e.step for e in events.Scalars("train/kl")] == [1, 2, 3]
    png = (run_dir / "learning_curve.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 1000


def test_progress_bar_reports_iteration_rate_and_returns(tmp_path, capsys):
    run_quiet(tiny_config(tmp_path / "run", iterations=2, progress=False), capsys)
    train.train(*resume(tmp_path / "run", iterations=4, progress=True))
    err = capsys.readouterr().err
    assert "4/4" in err and "agent-steps/s" in err and "global" in err


def test_cli_accepts_scheme_policy_and_time_budget_alias():
    run, config = parse_args(["--scheme", "concurrent", "--policy", "gru", "--time-budget", "2"])
    assert config.scheme == "concurrent" and config.policy == "gru"
    assert run.time_budget_minutes == 2.0 and run.algo == "trpo"


def test_cnn_policy_trains_on_image_observations(tmp_path, capsys):
    options = dict(TINY_ENV, obs_range=5, obs_layout="image_xy")
    result = run_quiet(tiny_config(tmp_path / "run", policy="cnn", env_options=options), capsys)
    assert result["iteration"] == 3 and math.isfinite(result["eval"]["mean_return"])


def test_cnn_on_vector_observations_fails_before_the_run_directory_exists(tmp_path):
    with pytest.raises(ValueError, match="cnn.*image observations"):
        train.train(*tiny_config(tmp_path / "run", policy="cnn"))
    assert not (tmp_path / "run").exists()


def test_a_learner_flag_of_another_algo_or_a_wrong_config_type_is_refused(tmp_path):
    with pytest.raises(TypeError, match="learner_config"):
        train.train(RunConfig(run_dir=str(tmp_path / "run")), object())  # type: ignore[arg-type]
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------------------------------------
# evaluation


class _FixedEpisodesEnv:
    """Env 0's episodes last 1 step and return 1; env 1's last 3 steps and return 10."""

    num_envs, num_agents = 2, 1
    lengths, values = np.array([1, 3]), np.array([1.0, 10.0], np.float32)

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict]:
        self.t = np.zeros(2, np.int64)
        return np.zeros((2, 1, 1), np.float32), {}

    def step(self, actions: np.ndarray) -> tuple:
        self.t += 1
        done = self.t % self.lengths == 0
        info = {"_episode": done, "episode": {"global_return": self.values.copy()}}
        return np.zeros((2, 1, 1), np.float32), np.zeros((2, 1)), done, done, info


class _CountingPolicy:
    def __init__(self) -> None:
        self.resets: list[Any] = []

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(obs.shape[:2], np.int32)

    def reset(self, mask: np.ndarray | None = None) -> None:
        self.resets.append(None if mask is None else mask.copy())


def test_evaluate_policy_takes_episodes_round_by_round():
    policy = _CountingPolicy()
    result = evaluate_policy(_FixedEpisodesEnv(), policy, episodes=3)
    # First-to-finish would give [1, 1, 1]: short episodes must not be over-represented.
    assert result["returns"] == [1.0, 10.0, 1.0]
    assert result["episodes"] == 3 and result["mean_return"] == pytest.approx(4.0)
    assert result["stderr"] == pytest.approx(np.std([1, 10, 1], ddof=1) / math.sqrt(3))
    assert policy.resets[0] is None and len(policy.resets) > 1


def test_evaluate_cli_writes_json(tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_quiet(tiny_config(run_dir, iterations=1), capsys)
    out = tmp_path / "out.json"
    evaluate_main([str(run_dir), "--episodes", "5", "--json", str(out)])
    printed = capsys.readouterr().out
    assert "trained" in printed and "heuristic" in printed and "random" in printed
    result = json.loads(out.read_text())
    for key in ("mean_return", "stderr", "episodes", "returns", "normalised_return"):
        assert key in result
    assert result["episodes"] == 5 and len(result["returns"]) == 5
    assert result["mean_return"] == pytest.approx(np.mean(result["returns"]))
    for name in ("policy", "heuristic", "random"):
        assert result[name]["episodes"] == 5
    assert result["iteration"] == 1
    saved = json.loads((run_dir / "eval.json").read_text())
    assert {"mean_return", "stderr", "episodes"} <= set(saved)


# ------------------------------------------------------------------------------------------------
# budgets, output, graceful stops, user errors


def test_a_time_budget_without_an_iteration_count_binds(tmp_path, capsys):
    run, learner = tiny_config(tmp_path / "run", iterations=None, time_budget_minutes=2 / 60)
    result = train.train(run, learner)
    assert result["stop_reason"] == "time_budget" and result["iteration"] > 3  # not 100
    assert RunConfig().iteration_limit == 100 and run.iteration_limit == math.inf
    out = capsys.readouterr().out
    assert out.splitlines()[0] == f"run directory: {tmp_path / 'run'}"  # printed at the start


def test_the_time_budget_bar_counts_seconds_of_the_budget(tmp_path, capsys):
    run, learner = tiny_config(
        tmp_path / "run", iterations=None, time_budget_minutes=1 / 60, progress="bar"
    )
    train.train(run, learner)
    err = capsys.readouterr().err
    assert "(time budget)" in err and "/1 s [" in err and "agent-steps/s" in err


def test_lines_report_each_interval_once_with_its_episode_count(tmp_path, capsys):
    run, learner = tiny_config(tmp_path / "run", iterations=6, log_every=3, progress="lines")
    train.train(run, learner)
    captured = capsys.readouterr()
    lines = [line for line in captured.out.splitlines() if line.startswith("iter ")]
    assert len(lines) == 2 and captured.err == ""  # no bar beside the lines
    # T = 4 steps of 5-step episodes in 3 envs: 3 iterations end 6 episodes (a seeded reset
    # every 10 iterations here, so none is cut).
    assert "(mean of 6 episodes, iters 1-3)" in lines[0]
    assert "(mean of 6 episodes, iters 4-6)" in lines[1]
    assert "eval (3 episodes): trained" in captured.out and " ± " in captured.out


def _signal_during_update(monkeypatch, at_iteration: int, signals: list[int]) -> None:
    """The learner's update raises ``signals`` in this process at its ``at_iteration``-th call."""
    from madrl_fast.algos.trpo import TRPOLearner

    update, calls = TRPOLearner.update, []

    def signalling_update(self, batch):
        calls.append(1)
        if len(calls) == at_iteration:
            for sig in signals:
                signal.raise_signal(sig)
        return update(self, batch)

    monkeypatch.setattr(TRPOLearner, "update", signalling_update)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_after_the_iteration_then_checkpoints_evaluates_and_plots(
    tmp_path, capsys, monkeypatch, sig
):
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN when pytest runs as a background job
    _signal_during_update(monkeypatch, 2, [sig])
    result = train.train(*tiny_config(tmp_path / "run", iterations=50))
    assert result["stop_reason"] == signal.Signals(sig).name and result["iteration"] == 2
    checkpoint = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert checkpoint["runner"]["iteration"] == 2
    assert json.loads((tmp_path / "run" / "eval.json").read_text())["episodes"] == 3
    assert (tmp_path / "run" / "learning_curve.png").exists()
    assert "stopping after this iteration" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGINT) is before  # handlers restored


def test_a_second_signal_abandons_the_iteration_and_skips_the_evaluation(
    tmp_path, capsys, monkeypatch
):
    _signal_during_update(monkeypatch, 3, [signal.SIGINT, signal.SIGINT])
    result = train.train(*tiny_config(tmp_path / "run", iterations=50))
    assert result["stop_reason"] == "interrupted" and result["eval"] is None
    assert result["iteration"] == 2  # the third iteration was abandoned
    checkpoint = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert checkpoint["runner"]["iteration"] == 2
    assert not (tmp_path / "run" / "eval.json").exists()
    assert (tmp_path / "run" / "learning_curve.png").exists()
    assert "evaluation skipped" in capsys.readouterr().out
    monkeypatch.undo()
    resumed = run_quiet(resume(tmp_path / "run", iterations=4), capsys)
    assert resumed["iteration"] == 4


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--resume", "{tmp}/missing"], "no config.json"),
        (["--policy", "cnn", "--run-dir", "{tmp}/run"], "needs image observations"),
        (["--env-option", "colour=1", "--run-dir", "{tmp}/run"], "unknown pursuit option"),
    ],
)
def test_cli_user_errors_are_one_line_and_leave_no_run_directory(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exit_info:
        train.main([a.format(tmp=tmp_path) for a in argv])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_cli_refuses_an_existing_run_and_a_damaged_checkpoint(tmp_path, capsys):
    run_quiet(tiny_config(tmp_path / "run", iterations=1), capsys)
    with pytest.raises(SystemExit):
        train.main(["--run-dir", str(tmp_path / "run")])
    assert "continue it with --resume" in capsys.readouterr().err
    (tmp_path / "run" / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit):
        train.main(["--resume", str(tmp_path / "run"), "--iterations", "2"])
    err = capsys.readouterr().err
    assert "unreadable checkpoint" in err and len(err.strip().splitlines()) == 1
