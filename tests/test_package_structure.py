"""Package structure: no import cycles, and MuJoCo / torch loaded only by what needs them."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "madrl_fast"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts}


def module_level_imports(path: Path, modules: set[str]) -> set[str]:
    """The package modules ``path`` imports at module level (imports inside functions and
    ``if __name__ == "__main__"`` blocks are lazy and do not count)."""
    found: set[str] = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # "from pkg import sub" imports pkg.sub when that is a module.
            names = [
                f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                for a in node.names
            ]
        else:
            continue
        found |= {n for n in names if n in modules}
    return found


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_no_module_imports_a_module_that_imports_it_back():
    modules = _modules()
    graph = {name: module_level_imports(path, set(modules)) for name, path in modules.items()}
    assert "madrl_fast.runner.loop" in graph["madrl_fast.runner"]  # the scan sees imports
    assert find_cycle(graph) is None, find_cycle(graph)


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
        cwd=PACKAGE.parent,
    )  # fmt: skip


def test_heuristics_and_train_import_without_mujoco():
    # sys.modules["mujoco"] = None makes "import mujoco" fail, as in a venv without it.
    code = (
        "import sys; sys.modules['mujoco'] = None\n"
        "import madrl_fast.heuristics, madrl_fast.train, madrl_fast.evaluate, madrl_fast.registry\n"
        "import madrl_fast.heuristics.pursuit, madrl_fast.envs.pettingzoo\n"
        "import madrl_fast as mf\n"
        "env = mf.make('pursuit', num_envs=2)\n"
        "print(type(madrl_fast.heuristics.make_policy(env)).__name__)\n"
    )
    done = _run(code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "PursuitHeuristic"
    # The guard itself works: Multi-Ant then fails to import.
    failed = _run("import sys; sys.modules['mujoco'] = None\nimport madrl_fast.envs.multiant")
    assert failed.returncode != 0 and "mujoco" in failed.stderr


@pytest.mark.parametrize(
    "module",
    ["madrl_fast", "madrl_fast.registry", "madrl_fast.heuristics", "madrl_fast.evaluate",
     "madrl_fast.envs.pursuit", "madrl_fast.envs.pettingzoo", "madrl_fast.demo"],
)  # fmt: skip
def test_modules_without_learners_import_neither_torch_nor_mujoco(module):
    done = _run(f"import sys, {module}; print(sorted({{'torch', 'mujoco'}} & set(sys.modules)))")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_console_scripts_resolve_to_functions_that_return_nothing():
    import inspect

    import tomllib

    from madrl_fast import registry

    scripts = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["project"]["scripts"]
    assert {"madrl-train", "madrl-evaluate", "madrl-watch", "madrl-bench"} <= set(scripts)
    for name, target in scripts.items():
        function = registry.load(target)
        # sys.exit(function()) is the script: a returned dict would become exit status 1.
        annotation = inspect.signature(function).return_annotation
        assert annotation in (None, "None"), (name, annotation)
