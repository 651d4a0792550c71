"""The benchmark runs end to end and reports well-formed, positive numbers.

No timing thresholds here: speed is shown by ``python -m madrl_fast.bench``, never asserted.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from madrl_fast import bench, registry
from madrl_fast.bench import cli, counterpart
from madrl_fast.bench.measure import draw_actions
from madrl_fast.envs.pursuit import PETTINGZOO_OPTIONS

# PettingZoo warns about its own module layout on import; not ours to act on.
pytestmark = pytest.mark.filterwarnings(
    "ignore:The old environment creation API:DeprecationWarning"
)

TINY = ["--quick", "--seconds", "0.01", "--warmup", "1"]


def _pettingzoo_importable() -> bool:
    try:
        from pettingzoo.sisl import pursuit_v5  # noqa: F401
    except (ImportError, gym.error.Error):  # sisl raises DependencyNotInstalled
        return False
    return True


def _check_measurement(r: dict, num_envs: int, num_threads: int) -> None:
    assert r["num_envs"] == num_envs and r["num_threads"] == num_threads
    assert r["n_agents"] == 8
    assert r["steps"] >= 1 and r["seconds"] > 0
    for key in ("env_steps_per_s", "agent_steps_per_s", "ms_per_step", "ms_per_env_step"):
        assert r[key] > 0, key
    # agent-steps/s is env steps/s times the agent count, by definition.
    assert r["agent_steps_per_s"] == pytest.approx(r["env_steps_per_s"] * 8)


def test_quick_run_structure_and_json(tmp_path: Path) -> None:
    path = tmp_path / "bench.json"
    argv = [
        "pursuit",
        *TINY,
        "--num-envs",
        "1",
        "4",
        "--num-threads",
        "1",
        "2",
        "--large",
        "--large-num-envs",
        "2",
        "--memory",
        "--memory-num-envs",
        "8",
        "--memory-steps",
        "20",
        "--json",
        str(path),
    ]
    r = bench.run(argv)
    assert r["task"] == "pursuit" and r["preset"] == "paper"
    assert r["config"]["x_size"] == 16 and r["config"]["n_pursuers"] == 8
    assert [(m["num_envs"], m["num_threads"]) for m in r["sweep"]] == [
        (1, 1),
        (4, 1),
        (1, 2),
        (4, 2),
    ]
    for m in r["sweep"]:
        _check_measurement(m, m["num_envs"], m["num_threads"])
    assert "pettingzoo" not in r  # only with --vs-pettingzoo

    large = r["large"]["ours"]
    assert large["n_agents"] == 200 and large["num_envs"] == 2 and large["num_threads"] == 1
    assert large["ms_per_env_step"] > 0

    mem = r["memory"]
    assert mem["env_steps"] == 8 * 20
    assert mem["rss_before_mib"] > 0 and mem["rss_after_mib"] > 0
    assert np.isfinite(mem["growth_mib"]) and len(mem["rss_trace_mib"]) >= 1

    assert json.loads(path.read_text()) == json.loads(json.dumps(r))


def test_preset_pettingzoo() -> None:
    r = bench.run(["pursuit", *TINY, "--preset", "pettingzoo", "--num-envs", "2"])
    assert r["preset"] == "pettingzoo" and r["config"]["obs_layout"] == "image_yx"
    _check_measurement(r["sweep"][0], 2, 1)


def test_vs_pettingzoo_reports_ratios() -> None:
    if not _pettingzoo_importable():  # checked here, not at collection, so the filter applies
        pytest.skip("pettingzoo[sisl] not importable")
    argv = [
        "pursuit",
        *TINY,
        "--num-envs",
        "4",
        "--num-threads",
        "2",
        "--vs-pettingzoo",
        "--pz-seconds",
        "0.05",
        "--large",
        "--large-num-envs",
        "1",
        "--pz-large-steps",
        "1",
    ]
    r = bench.run(argv)
    pz = r["pettingzoo"]
    assert pz["agent_steps_per_s"] > 0 and pz["steps"] >= 1
    for name in PETTINGZOO_OPTIONS:
        assert pz["kwargs"][name] == r["config"][name], name
    assert pz["ratio"]["best"] > 0 and pz["ratio"]["num_envs_1"] > 0
    # The sweep ran on two threads only, so the one-thread numbers were measured on the side.
    assert pz["ours_num_envs_1"]["num_envs"] == 1
    assert pz["ours_num_envs_1"]["num_threads"] == pz["ours_best"]["num_threads"] == 1
    assert pz["ours_best"]["num_envs"] in (1, 4)
    assert r["large"]["pettingzoo"]["ms_per_env_step"] > 0 and r["large"]["ratio"] > 0


def test_missing_pettingzoo_is_skipped(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    # The registry's counterpart names a module that does not exist.
    spec = registry.task("pursuit")
    missing = dataclasses.replace(spec.pettingzoo, module="madrl_fast_no_such_pkg.pursuit_v5")
    monkeypatch.setitem(registry.TASKS, "pursuit", dataclasses.replace(spec, pettingzoo=missing))
    r = bench.run(["pursuit", *TINY, "--num-envs", "1", "--vs-pettingzoo"])
    message = r["pettingzoo"]["skipped"]
    assert "madrl_fast_no_such_pkg.pursuit_v5 is not importable" in message
    assert "ModuleNotFoundError" in message
    assert "PettingZoo comparison skipped" in capsys.readouterr().out


def test_counterpart_builder_is_generic() -> None:
    with pytest.raises(ImportError, match="no_such_module_xyz is not importable"):
        counterpart.parallel_env("no_such_module_xyz", {})
    # Every registered counterpart names an importable kwargs function of our config.
    for env_id, spec in registry.TASKS.items():
        if spec.pettingzoo is not None:
            cfg = registry.load(spec.config)()
            kwargs = registry.load(spec.pettingzoo.kwargs)(cfg)
            assert isinstance(kwargs, dict) and kwargs, env_id
    ww = registry.load(registry.task("waterworld").pettingzoo.kwargs)
    cfg = registry.load(registry.task("waterworld").config)(n_poison=7)
    assert ww(cfg)["n_poisons"] == 7 and "n_poison" not in ww(cfg)


def test_task_without_counterpart_or_large_config(monkeypatch: pytest.MonkeyPatch) -> None:
    spec = registry.task("pursuit")
    bare = dataclasses.replace(spec.bench, large_config=None)
    monkeypatch.setitem(
        registry.TASKS, "pursuit", dataclasses.replace(spec, pettingzoo=None, bench=bare)
    )
    r = bench.run(["pursuit", *TINY, "--num-envs", "1", "--vs-pettingzoo", "--large"])
    assert r["pettingzoo"] == {"skipped": "this task has no PettingZoo counterpart"}
    assert r["large"] == {"skipped": "no large configuration"}


def test_help_documents_each_option_once_in_groups(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        bench.run(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    flags = [f for f in cli.build_parser()._option_string_actions if f.startswith("--")]
    for flag in flags:
        if flag == "--help":
            continue
        assert out.count(f"  {flag} ") + out.count(f"  {flag}\n") == 1, flag
    for field in dataclasses.fields(cli.BenchOptions):
        if field.name != "pz_path":  # one flag per task with an external counterpart instead
            assert " ".join(field.metadata["help"].split()[:3]) in " ".join(out.split())
    # Each flag sits in its field's group, the groups in the order of the fields.
    sections = {block.split(":\n")[0]: block for block in out.split("\n\n")}
    titles = [cli.RUN, cli.SWEEP, cli.PETTINGZOO, cli.LARGE, cli.MEMORY, cli.OUTPUT]
    assert [t for t in sections if t in titles] == titles
    for field in dataclasses.fields(cli.BenchOptions):
        flag = "--pz-waterworld-path" if field.name == "pz_path" else cli._flag_name(field.name)
        flag = "TASK" if field.name == "task" else flag
        assert f"  {flag}" in sections[field.metadata["group"]], flag
    assert "(default: 1 64 1024; --quick: 1 16)" in sections[cli.SWEEP]


def test_options_defaults_quick_and_presets() -> None:
    o = cli.BenchOptions(task="pursuit")
    assert (o.preset, o.num_envs, o.num_threads, o.seconds, o.warmup) == (
        "paper",
        [1, 64, 1024],
        [1, 2],
        1.0,
        20,
    )
    q = cli.BenchOptions(task="multiwalker", quick=True, seconds=0.5)
    assert q.preset == "pettingzoo"  # the registry's bench preset, not the task's first
    assert (q.num_envs, q.seconds, q.memory_steps, q.large_num_envs) == ([1, 16], 0.5, 100, 4)
    assert cli.BenchOptions(task="pursuit").num_envs is not o.num_envs  # no shared default
    with pytest.raises(ValueError, match="--warmup must be >= 0"):
        cli.BenchOptions(task="pursuit", warmup=-1)
    with pytest.raises(ValueError, match="unknown env_id"):
        cli.BenchOptions(task="nope")
    assert cli.parse_args(["waterworld", "--pz-waterworld-path", "X"]).pz_path == {
        "waterworld": "X"
    }


def test_registry_hooks_resolve() -> None:
    from madrl_fast.bench.profiles import multiwalker_kernel_profile

    hooks = {t: s.bench for t, s in registry.TASKS.items()}
    assert registry.load(hooks["multiwalker"].kernel_profile) is multiwalker_kernel_profile
    assert callable(registry.load(hooks["multiant"].physics_comparison))


def test_import_pulls_in_neither_torch_nor_mujoco() -> None:
    code = (
        "import sys, madrl_fast.bench, madrl_fast.bench.profiles\n"
        "print(sorted(m for m in ('torch', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"


def test_unknown_task_is_an_argparse_error(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        bench.run(["no_such_task", "--quick"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice" in err and "pursuit" in err


@pytest.mark.parametrize(
    "argv",
    [["--preset", "nope"], ["--num-envs", "0"], ["--seconds", "0"], ["--large-rounds", "0"]],
)
def test_bad_options_are_argparse_errors(argv: list[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        bench.run(["pursuit", "--quick", *argv])
    assert exc.value.code == 2


def test_draw_actions_covers_the_space() -> None:
    rng = np.random.default_rng(0)
    a = draw_actions(gym.spaces.Discrete(5), (100, 3), rng)
    assert a.shape == (100, 3) and a.dtype == np.int32 and a.min() == 0 and a.max() == 4
    box = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)
    b = draw_actions(box, (10,), rng)
    assert b.shape == (10, 2) and b.dtype == np.float32 and np.abs(b).max() <= 2.0


# -- waterworld ------------------------------------------------------------------------------
PZ_ENV_VAR = "MADRL_PZ_WATERWORLD_PATH"

# A stand-in for pettingzoo 1.25.0's waterworld_v4: enough of a ParallelEnv to be timed, and
# strict about the counts it is built with; episodes end after 3 steps so resets happen.
FAKE_WATERWORLD_V4 = """
import gymnasium as gym
import numpy as np


class _Env:
    def __init__(self, *, n_pursuers, n_evaders, n_poisons, n_coop, n_sensors, max_cycles, **rest):
        self.possible_agents = [f"pursuer_{i}" for i in range(n_pursuers)]
        self.agents = []
        self._space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._t = 0

    def action_space(self, agent):
        return self._space

    def reset(self, seed=None, options=None):
        self.agents, self._t = list(self.possible_agents), 0
        return {}, {}

    def step(self, actions):
        assert set(actions) == set(self.agents)
        self._t += 1
        if self._t >= 3:
            self.agents = []
        return {}, {}, {}, {}, {}

    def close(self):
        pass


def parallel_env(**kwargs):
    return _Env(**kwargs)
"""


def _fake_pettingzoo(root: Path, init: str, waterworld_v4: str | None = None) -> Path:
    """A ``pettingzoo`` package under ``root`` (a stand-in for a ``pip --target`` directory)."""
    (root / "pettingzoo" / "sisl").mkdir(parents=True)
    (root / "pettingzoo" / "__init__.py").write_text(init)
    (root / "pettingzoo" / "sisl" / "__init__.py").write_text("")
    if waterworld_v4 is not None:
        (root / "pettingzoo" / "sisl" / "waterworld_v4.py").write_text(waterworld_v4)
    return root


def _assert_how_to_create(message: str) -> None:
    assert "pip install --no-deps --target DIR" in message
    assert "pettingzoo==1.25.0" in message and "'pymunk>=6,<7'" in message
    assert "--pz-waterworld-path DIR" in message and PZ_ENV_VAR in message


def test_waterworld_quick_run_structure(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(PZ_ENV_VAR, raising=False)
    argv = [
        "waterworld",
        *TINY,
        "--num-envs",
        "1",
        "3",
        "--large",
        "--large-num-envs",
        "1",
        "--large-rounds",
        "2",
        "--memory",
        "--memory-num-envs",
        "2",
        "--memory-steps",
        "5",
    ]
    r = bench.run(argv)
    assert r["task"] == "waterworld" and r["preset"] == "paper"
    cfg = r["config"]
    assert (cfg["n_pursuers"], cfg["n_evaders"], cfg["n_poison"]) == (8, 10, 10)
    assert cfg["n_coop"] == 4 and cfg["n_sensors"] == 30
    assert [(m["num_envs"], m["num_threads"]) for m in r["sweep"]] == [(1, 1), (3, 1)]
    for m in r["sweep"]:
        _check_measurement(m, m["num_envs"], 1)
    assert "pettingzoo" not in r

    large = r["large"]
    assert large["config"] == {"n_pursuers": 100, "n_evaders": 200, "n_poison": 200}
    assert large["ours"]["n_agents"] == 100 and large["ours"]["num_envs"] == 1
    per_agent = large["us_per_agent_step"]
    assert per_agent["default_num_envs"] in (1, 3) and per_agent["large_num_envs"] == 1
    assert per_agent["default_us"] > 0 and per_agent["large_us"] > 0
    assert per_agent["ratio"] == pytest.approx(per_agent["large_us"] / per_agent["default_us"])
    # Two alternating rounds; each config is reported by its best (fastest) one.
    assert len(large["rounds"]) == 2
    assert per_agent["default_us"] == min(per_agent["default_us_rounds"])
    assert per_agent["large_us"] == min(per_agent["large_us_rounds"])
    assert per_agent["target"] == 3.0 and isinstance(per_agent["target_met"], bool)
    assert "pettingzoo" not in large
    assert r["memory"]["env_steps"] == 2 * 5


def test_waterworld_vs_pettingzoo_without_a_path_is_skipped(
    monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    monkeypatch.delenv(PZ_ENV_VAR, raising=False)
    argv = ["waterworld", *TINY, "--num-envs", "1", "--vs-pettingzoo", "--large"]
    argv += ["--large-num-envs", "1"]
    r = bench.run(argv)
    message = r["pettingzoo"]["skipped"]
    assert "none was given" in message
    _assert_how_to_create(message)
    assert r["large"]["pettingzoo"]["skipped"] == message and "ratio" not in r["large"]
    out = capsys.readouterr().out
    assert "PettingZoo comparison skipped" in out and "PettingZoo skipped" in out


def test_waterworld_vs_pettingzoo_import_failure_is_skipped(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A directory whose pettingzoo does not import, named by the environment variable.
    fake = _fake_pettingzoo(tmp_path, "raise ImportError('fake pettingzoo, broken on purpose')")
    monkeypatch.setenv(PZ_ENV_VAR, str(fake))
    r = bench.run(["waterworld", *TINY, "--num-envs", "1", "--vs-pettingzoo"])
    message = r["pettingzoo"]["skipped"]
    assert "is not importable from" in message and "broken on purpose" in message
    _assert_how_to_create(message)

    missing = str(tmp_path / "missing")
    argv = ["waterworld", *TINY, "--num-envs", "1", "--vs-pettingzoo"]
    r = bench.run([*argv, "--pz-waterworld-path", missing])  # the option wins over the variable
    assert (
        "is not a directory" in r["pettingzoo"]["skipped"] and missing in r["pettingzoo"]["skipped"]
    )


def test_waterworld_vs_pettingzoo_subprocess_reports_ratios(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(PZ_ENV_VAR, raising=False)
    fake = _fake_pettingzoo(tmp_path, "__version__ = '0.0.fake'\n", FAKE_WATERWORLD_V4)
    argv = [
        "waterworld",
        *TINY,
        "--num-envs",
        "2",
        "--vs-pettingzoo",
        "--pz-seconds",
        "0.05",
        "--pz-waterworld-path",
        str(fake),
        "--large",
        "--large-num-envs",
        "1",
        "--pz-large-steps",
        "1",
    ]
    r = bench.run(argv)
    pz = r["pettingzoo"]
    # The subprocess imported the directory's pettingzoo, not the installed one.
    assert pz["versions"]["pettingzoo"] == "0.0.fake"
    assert pz["module_file"].startswith(str(tmp_path)) and pz["path"] == str(fake)
    assert pz["kwargs"]["n_poisons"] == 10 and pz["kwargs"]["n_coop"] == 4
    assert pz["steps"] >= 1 and pz["agent_steps"] == 8 * pz["steps"]
    assert abs(pz["resets"] - pz["steps"] / 3) <= 1  # the fake's episodes last 3 steps
    assert pz["agent_steps_per_s"] > 0
    assert pz["ratio"]["best"] > 0 and pz["ratio"]["num_envs_1"] > 0
    assert pz["ours_num_envs_1"]["num_envs"] == 1 and pz["ours_best"]["num_envs"] in (1, 2)
    assert "shares its counts" in pz["note"] and "physics-engine rewrite" in pz["note"]
    large = r["large"]
    assert large["pettingzoo"]["kwargs"]["n_pursuers"] == 100
    assert large["pettingzoo"]["steps"] == 1 and large["pettingzoo"]["agent_steps"] == 100
    assert large["ratio"] > 0
