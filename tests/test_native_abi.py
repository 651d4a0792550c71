"""The C ABI contract: version, config mirroring, and errors returned as values."""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

import pytest

from madrl_fast import _native, registry
from madrl_fast._native import ffi, lib
from madrl_fast.envs.base import config_struct
from madrl_fast.envs.pursuit import PursuitConfig, to_struct

RUNTIME_FIELDS = {"num_envs", "num_threads", "seed", "first_env"}
# Every registered task with a C++ kernel: madrl_<kernel>_* and Madrl<Kernel>* in madrl.h.
NATIVE_KERNELS = [spec.native_kernel for spec in registry.TASKS.values() if spec.native_kernel]


def c_name(kernel: str, suffix: str = "") -> str:
    return f"Madrl{kernel.capitalize()}{suffix}"


def c_function(kernel: str, verb: str) -> Any:
    return getattr(lib, f"madrl_{kernel}_{verb}")


def config_class(kernel: str) -> type:
    (spec,) = [s for s in registry.TASKS.values() if s.native_kernel == kernel]
    return registry.load(spec.config)


def pointer_fields(struct_name: str) -> list[str]:
    return [name for name, f in ffi.typeof(struct_name).fields if f.type.kind == "pointer"]


def test_abi_version_matches_header() -> None:
    assert lib.madrl_abi_version() == lib.MADRL_ABI_VERSION >= 1


def test_every_sisl_kernel_is_registered() -> None:
    assert {"pursuit", "waterworld", "multiwalker"} <= set(NATIVE_KERNELS)


@pytest.mark.parametrize("kernel", NATIVE_KERNELS)
def test_python_config_mirrors_c_struct_field_for_field(kernel: str) -> None:
    c_fields = [name for name, _ in ffi.typeof(c_name(kernel, "Config")).fields]
    py_fields = [f.name for f in dataclasses.fields(config_class(kernel))]
    assert set(c_fields) == set(py_fields) | RUNTIME_FIELDS
    assert len(c_fields) == len(py_fields) + len(RUNTIME_FIELDS)


@dataclasses.dataclass(frozen=True)
class _PartialPursuitConfig:
    """Two of PursuitConfig's fields and one that MadrlPursuitConfig lacks."""

    x_size: int = 16
    y_size: int = 16
    not_in_c: int = 0


def test_config_struct_names_the_fields_without_a_twin() -> None:
    cfg, ctype = PursuitConfig(), "MadrlPursuitConfig *"
    runtime = dict(num_envs=1, num_threads=1, seed=0, first_env=0)
    with pytest.raises(TypeError, match=r"without a Python twin: \[.*'n_pursuers'") as info:
        config_struct(ctype, _PartialPursuitConfig(), {}, **runtime)
    assert "without a C twin: ['not_in_c']" in str(info.value)
    with pytest.raises(TypeError, match=r"without a Python twin: \['seed'\]"):
        config_struct(ctype, cfg, {}, num_envs=1, num_threads=1, first_env=0)
    with pytest.raises(TypeError, match=r"without a C twin: \['threads'\]"):
        config_struct(ctype, cfg, {}, **runtime, threads=2)
    with pytest.raises(TypeError, match=r"the config lacks: \['no_such_option'\]"):
        config_struct(ctype, cfg, {"no_such_option": {}}, **runtime)


def test_errors_are_status_codes_with_messages() -> None:
    cfg = to_struct(PursuitConfig(), num_envs=1, num_threads=1, seed=0)
    cfg.obs_range = 6  # bypasses Python validation: the kernel must still refuse it
    out = ffi.new("MadrlPursuit **")
    assert lib.madrl_pursuit_create(cfg, ffi.NULL, out) == lib.MADRL_ERR_ARG
    assert out[0] == ffi.NULL
    assert "obs_range" in ffi.string(lib.madrl_last_error()).decode()
    with pytest.raises(ValueError, match="obs_range must be odd"):
        _native.check(lib.MADRL_ERR_ARG)


def test_dims_report_layout() -> None:
    cfg = to_struct(PursuitConfig(n_pursuers=3, n_evaders=2), num_envs=2, num_threads=1, seed=0)
    out = ffi.new("MadrlPursuit **")
    _native.check(lib.madrl_pursuit_create(cfg, ffi.NULL, out))
    try:
        dims = ffi.new("MadrlPursuitDims *")
        _native.check(lib.madrl_pursuit_dims(out[0], dims))
        assert (dims.num_envs, dims.n_agents, dims.n_evaders) == (2, 3, 2)
        assert dims.obs_dim == 3 * 49 + 1 and (dims.x_size, dims.y_size) == (16, 16)
    finally:
        lib.madrl_pursuit_destroy(out[0])


# ------------------------------------------------------------------ NULL pointers, per kernel ---


class Handle:
    """A kernel handle made through cffi alone (the task module's ``to_struct`` builds the
    default config), with every buffer of a step and of a state allocated generously."""

    def __init__(self, kernel: str) -> None:
        module = importlib.import_module(config_class(kernel).__module__)
        struct = module.to_struct(config_class(kernel)(), num_envs=2, num_threads=1, seed=0)
        create = c_function(kernel, "create")
        create_args = ffi.typeof(create).args
        self.create_extras = [ffi.NULL] * (len(create_args) - 2)  # e.g. Pursuit's user_map
        out = ffi.new(create_args[-1])
        _native.check(create(struct, *self.create_extras, out))
        self.kernel, self.handle = kernel, out[0]
        dims = ffi.new(c_name(kernel, "Dims *"))
        _native.check(c_function(kernel, "dims")(self.handle, dims))
        self.size = dims.num_envs * dims.n_agents * max(dims.obs_dim, 64) + 4096
        self.keep: list[Any] = []
        self.obs = self.array(ffi.typeof("float *"))
        step_args = ffi.typeof(c_function(kernel, "step")).args
        self.actions = self.array(step_args[1])  # zeros: a valid action of every task
        self.step_extras = [ffi.NULL] * (len(step_args) - 3)  # e.g. Pursuit's evader_actions
        self.out = self.filled(c_name(kernel, "StepOut"))
        self.state = self.filled(c_name(kernel, "State"))

    def array(self, pointer_type: Any) -> Any:
        self.keep.append(ffi.new(f"{pointer_type.item.cname}[]", self.size))
        return self.keep[-1]

    def filled(self, struct_name: str) -> Any:
        """A new struct whose pointer fields all point at fresh zeroed arrays."""
        struct = ffi.new(f"{struct_name} *")
        fields = dict(ffi.typeof(struct_name).fields)
        for name in pointer_fields(struct_name):
            setattr(struct, name, self.array(fields[name].type))
        return struct

    def step(self, actions: Any = None, out: Any = None) -> None:
        actions = self.actions if actions is None else actions
        out = self.out if out is None else out
        _native.check(c_function(self.kernel, "step")(self.handle, actions, *self.step_extras, out))

    def reset(self, obs: Any) -> None:
        _native.check(c_function(self.kernel, "reset")(self.handle, 1, 0, obs))

    def get_state(self, state: Any) -> None:
        _native.check(c_function(self.kernel, "get_state")(self.handle, 0, state))

    def close(self) -> None:
        c_function(self.kernel, "destroy")(self.handle)


@pytest.fixture(params=NATIVE_KERNELS)
def handle(request: pytest.FixtureRequest):
    h = Handle(request.param)
    yield h
    h.close()


def test_step_and_reset_run_with_every_buffer_given(handle: Handle) -> None:
    handle.reset(handle.obs)
    for _ in range(3):
        handle.step()
    handle.get_state(handle.state)


@pytest.mark.parametrize("kernel", NATIVE_KERNELS)
def test_null_handles_are_refused_not_dereferenced(kernel: str) -> None:
    calls = {
        "dims": (ffi.new(c_name(kernel, "Dims *")),),
        "reset": (0, 0, ffi.new("float[4]")),
        "step": (ffi.NULL,) * (len(ffi.typeof(c_function(kernel, "step")).args) - 1),
        "get_state": (0, ffi.new(c_name(kernel, "State *"))),
    }
    for verb, args in calls.items():
        assert c_function(kernel, verb)(ffi.NULL, *args) == lib.MADRL_ERR_ARG, verb
        assert "env handle is NULL" in ffi.string(lib.madrl_last_error()).decode()
    c_function(kernel, "destroy")(ffi.NULL)  # documented as safe


@pytest.mark.parametrize("kernel", NATIVE_KERNELS)
def test_create_refuses_null_config_and_out(kernel: str) -> None:
    create = c_function(kernel, "create")
    create_args = ffi.typeof(create).args
    extras = [ffi.NULL] * (len(create_args) - 2)
    out = ffi.new(create_args[-1])
    with pytest.raises(ValueError, match="config must not be NULL"):
        _native.check(create(ffi.NULL, *extras, out))
    assert out[0] == ffi.NULL
    with pytest.raises(ValueError, match="out must not be NULL"):
        _native.check(create(ffi.new(create_args[0]), *extras, ffi.NULL))


def test_reset_refuses_null_obs(handle: Handle) -> None:
    with pytest.raises(ValueError, match=rf"madrl_{handle.kernel}_reset: obs must not be NULL"):
        handle.reset(ffi.NULL)


def test_step_refuses_null_actions_and_out(handle: Handle) -> None:
    with pytest.raises(ValueError, match="actions must not be NULL"):
        handle.step(actions=ffi.NULL)
    with pytest.raises(ValueError, match="out must not be NULL"):
        handle.step(out=ffi.NULL)


def test_step_refuses_each_null_output_buffer_by_name(handle: Handle) -> None:
    fields = pointer_fields(c_name(handle.kernel, "StepOut"))
    assert {"obs", "final_obs", "rewards", "terminated", "episode_return"} <= set(fields)
    for field in fields:
        saved = getattr(handle.out, field)
        setattr(handle.out, field, ffi.NULL)
        with pytest.raises(ValueError, match=rf"madrl_{handle.kernel}_step: .*out->{field} is"):
            handle.step()
        setattr(handle.out, field, saved)
    handle.step()  # every check runs before any env moves: nothing was left half-stepped


def test_get_state_refuses_each_null_array_by_name(handle: Handle) -> None:
    with pytest.raises(ValueError, match="state must not be NULL"):
        handle.get_state(ffi.NULL)
    for field in pointer_fields(c_name(handle.kernel, "State")):
        saved = getattr(handle.state, field)
        setattr(handle.state, field, ffi.NULL)
        with pytest.raises(ValueError, match=rf"state->{field} must not be NULL"):
            handle.get_state(handle.state)
        setattr(handle.state, field, saved)


def test_discrete_actions_from_i64_checks_then_narrows() -> None:
    import numpy as np

    src = np.array([0, 4, 2, 1], np.int64)
    dst = np.full(4, -9, np.int32)
    copy = lib.madrl_discrete_actions_from_i64
    assert copy(ffi.from_buffer("int64_t[]", src), 4, 5, ffi.from_buffer("int32_t[]", dst)) == 0
    assert dst.tolist() == [0, 4, 2, 1]
    # Out of range below, above and beyond int32 (which a plain narrowing would wrap into range):
    # refused, and dst is untouched.
    for bad in (-1, 5, 2**32 + 1):
        src[2] = bad
        dst[:] = -9
        status = copy(ffi.from_buffer("int64_t[]", src), 4, 5, ffi.from_buffer("int32_t[]", dst))
        assert status == lib.MADRL_ERR_ARG
        assert "out of range" in ffi.string(lib.madrl_last_error()).decode()
        assert dst.tolist() == [-9] * 4
    assert copy(ffi.NULL, 0, 5, ffi.NULL) == 0  # nothing to read or write
    assert copy(ffi.NULL, 4, 5, ffi.from_buffer("int32_t[]", dst)) == lib.MADRL_ERR_ARG
    assert copy(ffi.from_buffer("int64_t[]", src), -1, 5, ffi.NULL) == lib.MADRL_ERR_ARG
