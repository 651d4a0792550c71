"""A task's PettingZoo counterpart (``TaskSpec.pettingzoo`` in :mod:`madrl_fast.registry`),
built and timed on our resolved configuration.

The counterpart is ``parallel_env(render_mode=None, **kwargs(config))`` of its module, built by
:func:`parallel_env` for every task.  One that only another PettingZoo release than the
installed one has (``release`` set, e.g. Waterworld's ``waterworld_v4``, which left PettingZoo
after 1.25.0 and needs ``pymunk<7``) is timed in a subprocess (:func:`child`) whose
``PYTHONPATH`` starts with a directory holding that release, made by :func:`install_command`;
the directory comes from ``--pz-<task>-path`` or the counterpart's ``env_var``.

Nothing here prints: a timing is returned as a dict, a reason for not timing as a string.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import json
import math
import os
import shlex
import subprocess
import sys
from typing import Any

import madrl_fast
from madrl_fast import registry
from madrl_fast.bench.measure import measure_parallel_env

SUBPROCESS_TIMEOUT_S = 900.0  # an external PettingZoo run that takes longer is abandoned


def parallel_env(module_name: str, kwargs: dict[str, Any], where: str = "") -> Any:
    """``module_name.parallel_env(render_mode=None, **kwargs)``; ImportError saying so when the
    module does not import (whatever stops it: PettingZoo's sisl extra raises its own
    DependencyNotInstalled, an old release may fail otherwise); ``where`` says from where."""
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:
        raise ImportError(
            f"{module_name} is not importable{where} ({type(exc).__name__}: {exc})"
        ) from exc
    return module.parallel_env(render_mode=None, **kwargs)


def install_command(cp: registry.PettingZooCounterpart, target: str = "DIR") -> str:
    """The pip command that makes a directory holding an external counterpart's release."""
    words = [sys.executable, "-m", "pip", "install", "--no-deps", "--target", target]
    return shlex.join([*words, *cp.release])


def path_flag(env_id: str) -> str:
    """The command-line option naming the directory of ``env_id``'s external counterpart."""
    return f"--pz-{env_id}-path"


def how_to_create(cp: registry.PettingZooCounterpart, env_id: str) -> str:
    return (
        f"create the directory with `{install_command(cp)}` ({', '.join(cp.shared)} come from "
        f"this interpreter), then pass {path_flag(env_id)} DIR or set {cp.env_var}=DIR"
    )


def _versions(names: list[str]) -> dict[str, str | None]:
    """The versions of the already imported distributions ``names`` (None: unknown)."""
    found: dict[str, str | None] = {}
    for name in names:
        mod = sys.modules.get(name)
        version = getattr(mod, "__version__", None) or getattr(mod, "version", None)
        if not isinstance(version, str):
            try:
                version = importlib.metadata.version(name)
            except importlib.metadata.PackageNotFoundError:
                version = None
        found[name] = version
    return found


def child(spec_json: str) -> None:
    """The subprocess side of an external counterpart (run through ``python -c``): times
    ``parallel_env`` of ``spec["module"]`` and writes the result as one JSON line to stdout,
    ``{"error": ...}`` when the module does not import (the protocol with the parent process,
    not a report)."""
    spec = json.loads(spec_json)
    try:
        env = parallel_env(spec["module"], spec["kwargs"], f" from {spec['path']!r}")
    except ImportError as exc:
        sys.stdout.write(json.dumps({"error": str(exc)}) + "\n")
        return
    top = sys.modules[spec["module"].partition(".")[0]]
    seconds = math.inf if spec["seconds"] is None else spec["seconds"]
    result = measure_parallel_env(env, seconds, spec["warmup"], spec["seed"], spec["max_steps"])
    result.update(versions=_versions(spec["versions"]), module_file=getattr(top, "__file__", None))
    sys.stdout.write(json.dumps(result) + "\n")


def measure_external(
    cp: registry.PettingZooCounterpart,
    path: str,
    kwargs: dict[str, Any],
    seconds: float,
    warmup: int,
    seed: int,
    max_steps: int | None = None,
) -> dict[str, Any]:
    """Times ``cp`` built with ``kwargs`` in a subprocess whose ``PYTHONPATH`` starts with
    ``path``.  Raises ImportError when ``cp.module`` does not import there, RuntimeError when
    the subprocess fails otherwise."""
    path = os.path.abspath(path)
    spec = {
        "module": cp.module,
        "kwargs": kwargs,
        "path": path,
        "seconds": None if math.isinf(seconds) else seconds,
        "warmup": warmup,
        "seed": seed,
        "max_steps": max_steps,
        "versions": list(cp.versions),
    }
    # The target directory first (it shadows the installed PettingZoo), then this checkout.
    root = os.path.dirname(os.path.dirname(os.path.abspath(madrl_fast.__file__)))
    paths = [path, root, os.environ.get("PYTHONPATH", "")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in paths if p))
    code = "import sys\nfrom madrl_fast.bench.counterpart import child\nchild(sys.argv[1])"
    try:
        proc = subprocess.run(
            [sys.executable, "-c", code, json.dumps(spec)],
            env=env,
            capture_output=True,
            text=True,
            timeout=SUBPROCESS_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired as exc:
        raise RuntimeError(f"no result within {SUBPROCESS_TIMEOUT_S:g} s") from exc
    try:
        out = json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        out = None
    if proc.returncode != 0 or not isinstance(out, dict):
        why = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"the subprocess failed (exit status {proc.returncode}: {why})")
    if "error" in out:
        raise ImportError(out["error"])
    return {"kwargs": kwargs, "path": path, **out}


def time_counterpart(
    options: Any, config: Any, seconds: float, warmup: int, max_steps: int | None = None
) -> dict[str, Any] | str:
    """Times the PettingZoo counterpart of ``options.task`` on our resolved ``config`` (in this
    process, or in a subprocess for an external release from the directory in
    ``options.pz_path``, else the one its environment variable names), seeded with
    ``options.seed``: the measurement with the kwargs it was built with, or why there is none."""
    env_id, seed = options.task, options.seed
    cp = registry.task(env_id).pettingzoo
    if cp is None:
        return "this task has no PettingZoo counterpart"
    try:
        kwargs = registry.load(cp.kwargs)(config)
    except ValueError as exc:  # our config has no equivalent there
        return str(exc)
    if not cp.external:
        try:
            env = parallel_env(cp.module, kwargs)
        except ImportError as exc:
            return str(exc)
        return {"kwargs": kwargs, **measure_parallel_env(env, seconds, warmup, seed, max_steps)}
    wanted = f"{cp.module} needs {' and '.join(cp.release)} in a directory of its own"
    how = how_to_create(cp, env_id)
    path = options.pz_path.get(env_id) or os.environ.get(cp.env_var)
    if not path:
        return f"{wanted}, and none was given; {how}"
    if not os.path.isdir(path):
        return f"{wanted}, and {path!r} is not a directory; {how}"
    try:
        return measure_external(cp, path, kwargs, seconds, warmup, seed, max_steps)
    except ImportError as exc:
        return f"{exc}; {how}"
    except RuntimeError as exc:
        return f"{cp.module} from {path!r}: {exc}"
