"""The task registry: everything the package knows about a task, in one entry per task id.

Each :class:`TaskSpec` names its pieces as lazy ``"module:attribute"`` strings, so listing the
tasks, or importing any module that reads this one, imports no kernel, no MuJoCo and no torch;
:func:`load` imports a piece on first use.  What reads the registry:

* ``madrl_fast.make`` / ``pettingzoo_env`` (``env``), the training CLI's ``--env`` choices;
* ``madrl_fast.heuristics.make_policy`` (``heuristic``);
* the benchmark (``bench``: its default and large configs, optional hooks) and the PettingZoo
  comparisons (``pettingzoo``);
* the parametrized contract tests (``test_configs``, ``native_kernel``).

Adding a task: its kernel source under ``csrc/`` (listed in ``csrc/SOURCES``) for a native one,
its env module under ``madrl_fast/envs/``, its heuristic module under ``madrl_fast/heuristics/``,
and one :func:`register` call below (``docs/DESIGN.md``, "Adding a task").
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class PettingZooCounterpart:
    """The PettingZoo env that a task reproduces (for comparisons and the benchmark).

    ``module`` is imported and its ``parallel_env(render_mode=None, **kwargs(env.config))``
    built.  When the installed PettingZoo lacks it (``release`` is set), it only runs in a
    subprocess whose ``PYTHONPATH`` starts with a directory holding that release (see
    ``madrl_fast.bench.counterpart``).
    """

    module: str
    """e.g. ``"pettingzoo.sisl.pursuit_v5"``."""
    kwargs: str
    """``"module:function"``: our resolved config -> that env's ``parallel_env`` kwargs."""
    release: tuple[str, ...] = ()
    """Requirements of the other release (``pip install --no-deps --target DIR ...``); empty
    when the installed PettingZoo has the env."""
    shared: tuple[str, ...] = ()
    """Packages the subprocess takes from this interpreter instead of DIR."""
    env_var: str = ""
    """Environment variable naming DIR when no command-line path is given."""
    note: str = ""
    """How to read a speed ratio against it."""
    versions: tuple[str, ...] = ("pettingzoo",)
    """Distributions whose versions a comparison reports."""

    @property
    def external(self) -> bool:
        return bool(self.release)


@dataclass(frozen=True)
class BenchSpec:
    """What ``python -m madrl_fast.bench TASK`` measures for a task."""

    default_config: dict[str, Any]
    """The configuration of the sweep (and the default of the ratios)."""
    preset_configs: dict[str, dict[str, Any]] | None = None
    """Per preset, the sweep's configuration where it is not ``default_config`` (e.g. a preset
    benchmarked on its own defaults)."""
    preset: str | None = None
    """The preset the benchmark runs by default (None: the task's first preset)."""
    large_config: dict[str, Any] | None = None
    """The paper's large variant (``--large``)."""
    large_target: float | None = None
    """The aim for the large config's µs per agent-step over the default config's."""
    kernel_profile: str | None = None
    """``"module:function"`` timing the kernel's own internal timers, if it has any:
    ``(env_id, preset, config, num_envs, seconds, seed) -> dict``."""
    physics_comparison: str | None = None
    """``"module:function"`` comparing the env with its bare physics engine, if it has one:
    ``(options: madrl_fast.bench.cli.BenchOptions) -> dict``."""


@dataclass(frozen=True)
class TaskSpec:
    """One task: how to build it and everything that goes with it."""

    id: str
    env: str
    """``"module:class"`` of the vectorised env (``madrl_fast.envs.base.VecEnv``)."""
    config: str
    """``"module:class"`` of the config dataclass; the env module's ``PRESETS`` hold its
    presets."""
    presets: tuple[str, ...]
    """Preset names; the first is the default of ``make``."""
    adapter_preset: str | None
    """The preset the PettingZoo adapter uses by default (None: the env's own default)."""
    heuristic: str | None = None
    """``"module:function"``: ``(env, seed=0, **options) -> batch policy``."""
    pettingzoo: PettingZooCounterpart | None = None
    bench: BenchSpec | None = None
    native_kernel: str | None = None
    """The C ABI prefix (``madrl_<kernel>_*``, ``Madrl<Kernel>Config``), for a native kernel."""
    test_configs: tuple[dict[str, Any], ...] = ()
    """Small option sets (``preset`` included) the contract tests build the task with."""
    requires: tuple[str, ...] = ()
    """Optional Python packages the env module imports (e.g. ``mujoco``)."""


TASKS: dict[str, TaskSpec] = {}


def register(spec: TaskSpec, replace: bool = False) -> TaskSpec:
    """Adds ``spec`` under ``spec.id`` (``replace=True`` to overwrite an existing entry)."""
    if not isinstance(spec, TaskSpec):
        raise TypeError(f"spec must be a TaskSpec, got {type(spec).__name__}")
    if spec.id in TASKS and not replace:
        raise ValueError(f"task {spec.id!r} is already registered (pass replace=True)")
    TASKS[spec.id] = spec
    return spec


def task(env_id: str) -> TaskSpec:
    """The registered spec of ``env_id`` (``ValueError`` naming the known ids otherwise)."""
    try:
        return TASKS[env_id]
    except (KeyError, TypeError):
        raise ValueError(f"unknown env_id {env_id!r}; available: {sorted(TASKS)}") from None


def load(target: str) -> Any:
    """Imports ``"module:attribute"`` and returns the attribute."""
    module, sep, name = target.partition(":")
    if not sep or not module or not name:
        raise ValueError(f"expected 'module:attribute', got {target!r}")
    return getattr(importlib.import_module(module), name)


def env_class(env_id: str) -> type:
    return load(task(env_id).env)


def env_spec(env_id: str, env: str, **fields: Any) -> TaskSpec:
    """A minimal spec around an env class (tests, third-party tasks): no heuristic, no
    counterpart, no bench entry, no presets unless ``fields`` say otherwise."""
    defaults: dict[str, Any] = dict(config="", presets=(), adapter_preset=None)
    return TaskSpec(id=env_id, env=env, **{**defaults, **fields})


# ------------------------------------------------------------------------------------------------
# the four SISL tasks

register(
    TaskSpec(
        id="pursuit",
        env="madrl_fast.envs.pursuit:PursuitEnv",
        config="madrl_fast.envs.pursuit:PursuitConfig",
        presets=("paper", "pettingzoo"),
        adapter_preset="pettingzoo",
        heuristic="madrl_fast.heuristics.pursuit:make_heuristic",
        pettingzoo=PettingZooCounterpart(
            module="pettingzoo.sisl.pursuit_v5",
            kwargs="madrl_fast.envs.pursuit:pettingzoo_kwargs",
        ),
        bench=BenchSpec(
            default_config=dict(x_size=16, y_size=16, n_pursuers=8, n_evaders=30, obs_range=7),
            large_config=dict(
                x_size=128,
                y_size=128,
                n_pursuers=200,
                n_evaders=200,
                obs_range=21,
                surround=False,
                n_catch=16,
            ),
        ),
        native_kernel="pursuit",
        test_configs=(
            dict(preset="paper", x_size=8, y_size=8, n_pursuers=3, n_evaders=4, max_cycles=12),
            dict(preset="pettingzoo", x_size=8, y_size=8, n_pursuers=2, n_evaders=3, max_cycles=9),
            dict(preset="paper", n_pursuers=4, n_evaders=6, max_cycles=20),  # the 16x16 map
        ),
    )
)

register(
    TaskSpec(
        id="waterworld",
        env="madrl_fast.envs.waterworld:WaterworldEnv",
        config="madrl_fast.envs.waterworld:WaterworldConfig",
        presets=("paper", "pettingzoo"),
        adapter_preset="pettingzoo",
        heuristic="madrl_fast.heuristics.waterworld:make_heuristic",
        pettingzoo=PettingZooCounterpart(
            module="pettingzoo.sisl.waterworld_v4",
            kwargs="madrl_fast.envs.waterworld:waterworld_v4_kwargs",
            release=("pettingzoo==1.25.0", "pymunk>=6,<7"),
            shared=("numpy", "gymnasium", "cffi", "pygame", "scipy"),
            env_var="MADRL_PZ_WATERWORLD_PATH",
            note=(
                "the pettingzoo preset is waterworld_v4 itself; the paper preset only shares "
                "its counts (v4 is a physics-engine rewrite)"
            ),
            versions=("pettingzoo", "pymunk"),
        ),
        bench=BenchSpec(
            # The paper preset, spelled out; waterworld_v4 (pettingzoo) on its own defaults.
            default_config=dict(n_pursuers=8, n_evaders=10, n_poison=10, n_coop=4, n_sensors=30),
            preset_configs={"pettingzoo": {}},
            large_config=dict(n_pursuers=100, n_evaders=200, n_poison=200),
            large_target=3.0,
        ),
        native_kernel="waterworld",
        test_configs=(
            dict(preset="paper", n_pursuers=3, n_evaders=3, n_poison=3, n_coop=2, max_cycles=12),
            dict(preset="pettingzoo", n_pursuers=3, n_evaders=3, n_poison=3, max_cycles=12),
        ),
    )
)

register(
    TaskSpec(
        id="multiwalker",
        env="madrl_fast.envs.multiwalker:MultiwalkerEnv",
        config="madrl_fast.envs.multiwalker:MultiwalkerConfig",
        presets=("paper", "pettingzoo"),
        adapter_preset="pettingzoo",
        heuristic="madrl_fast.heuristics.multiwalker:make_heuristic",
        pettingzoo=PettingZooCounterpart(
            module="pettingzoo.sisl.multiwalker_v9",
            kwargs="madrl_fast.envs.multiwalker:pettingzoo_kwargs",
        ),
        bench=BenchSpec(
            default_config=dict(n_walkers=3),
            preset="pettingzoo",
            large_config=dict(n_walkers=10),
            kernel_profile="madrl_fast.bench.profiles:multiwalker_kernel_profile",
        ),
        native_kernel="multiwalker",
        test_configs=(
            dict(preset="paper", n_walkers=2, max_cycles=15),
            dict(preset="pettingzoo", n_walkers=3, max_cycles=15),
        ),
    )
)

register(
    TaskSpec(
        id="multiant",
        env="madrl_fast.envs.multiant:MultiAntEnv",
        config="madrl_fast.envs.multiant:MultiAntConfig",
        presets=("paper",),
        adapter_preset="paper",
        heuristic="madrl_fast.heuristics.multiant:make_heuristic",
        bench=BenchSpec(
            default_config=dict(n_legs=4),
            large_config=dict(n_legs=10),
            physics_comparison="madrl_fast.bench.multiant:compare_with_mujoco",
        ),
        test_configs=(dict(preset="paper", n_legs=3, max_cycles=10),),
        requires=("mujoco",),
    )
)
