"""The C ABI contract: version, config mirroring, and errors returned as values."""

from __future__ import annotations

import dataclasses

import pytest

from madrl_fast import _native
from madrl_fast._native import ffi, lib
from madrl_fast.envs.pursuit import PursuitConfig, to_struct

RUNTIME_FIELDS = {"num_envs", "num_threads", "seed"}


def test_abi_version_matches_header() -> None:
    assert lib.madrl_abi_version() == lib.MADRL_ABI_VERSION >= 1


def test_python_config_mirrors_c_struct_field_for_field() -> None:
    c_fields = [name for name, _ in ffi.typeof("MadrlPursuitConfig").fields]
    py_fields = [f.name for f in dataclasses.fields(PursuitConfig)]
    assert set(c_fields) == set(py_fields) | RUNTIME_FIELDS
    assert len(c_fields) == len(py_fields) + len(RUNTIME_FIELDS)


def test_errors_are_status_codes_with_messages() -> None:
    cfg = to_struct(PursuitConfig(), num_envs=1, num_threads=1, seed=0)
    cfg.obs_range = 6  # bypasses Python validation: the kernel must still refuse it
    out = ffi.new("MadrlPursuit **")
    assert lib.madrl_pursuit_create(cfg, ffi.NULL, out) == lib.MADRL_ERR_ARG
    assert out[0] == ffi.NULL
    assert "obs_range" in ffi.string(lib.madrl_last_error()).decode()
    with pytest.raises(ValueError, match="obs_range must be odd"):
        _native.check(lib.MADRL_ERR_ARG)


def test_null_handles_are_refused_not_dereferenced() -> None:
    dims = ffi.new("MadrlPursuitDims *")
    assert lib.madrl_pursuit_dims(ffi.NULL, dims) == lib.MADRL_ERR_ARG
    obs = ffi.new("float[4]")
    assert lib.madrl_pursuit_reset(ffi.NULL, 0, 0, obs) == lib.MADRL_ERR_ARG
    lib.madrl_pursuit_destroy(ffi.NULL)  # documented as safe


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
