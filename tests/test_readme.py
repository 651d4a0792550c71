"""The README runs: every Python block on its own, every command it shows parses, and the
quickstart's train → evaluate → watch sequence works end to end (with a short budget)."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```(\w+)\n(.*?)```", README, re.S)
PYTHON_BLOCKS = [code for lang, code in BLOCKS if lang == "python"]
COMMANDS = [
    line.split("  #")[0].strip()
    for lang, code in BLOCKS
    if lang == "bash"
    for line in code.splitlines()
    if line.startswith("python -m madrl_fast.")
]


def _run(args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    done = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{args}\n{done.stdout[-2000:]}\n{done.stderr[-4000:]}"
    return done


def test_the_readme_has_blocks_to_check():
    assert len(PYTHON_BLOCKS) >= 8 and len(COMMANDS) >= 12


@pytest.mark.parametrize("index", range(len(PYTHON_BLOCKS)))
def test_python_block_runs_on_its_own(index, tmp_path):
    script = tmp_path / "block.py"
    script.write_text(PYTHON_BLOCKS[index])
    _run([sys.executable, str(script)], tmp_path)


# module -> "module:function" parsing its argv (argparse exits on an unknown flag or value).
PARSERS = {
    "madrl_fast.train": "madrl_fast.runner.cli:parse_args",
    "madrl_fast.evaluate": "madrl_fast.runner.evaluate_cli:build_parser",
    "madrl_fast.watch": "madrl_fast.watch:build_parser",
    "madrl_fast.demo": "madrl_fast.demo:build_parser",
    "madrl_fast.bench": "madrl_fast.bench.cli:parse_args",
    "madrl_fast.bench.clients": "madrl_fast.bench.clients:build_parser",
    "madrl_fast.bench.a3c_workers": "madrl_fast.bench.a3c_workers:build_parser",
    "madrl_fast.bench.curriculum": "madrl_fast.bench.curriculum:build_parser",
    "madrl_fast.bench.ray_workers": "madrl_fast.bench.ray_workers:build_parser",
    "madrl_fast.experiments": "madrl_fast.experiments.cli:build_parser",
    "madrl_fast.experiments.readme": "madrl_fast.experiments.readme:build_parser",
    "madrl_fast.planning": "madrl_fast.planning.table3:build_parser",
}


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_parses(command, capsys):

    words = shlex.split(command)
    module, argv = words[2], words[3:]
    assert module in PARSERS, f"the README runs a module without a parser entry: {module}"
    if "--help" in argv:
        with pytest.raises(SystemExit) as exit_info:
            _parse(PARSERS[module], argv)
        assert exit_info.value.code == 0 and "usage:" in capsys.readouterr().out
    else:
        _parse(PARSERS[module], argv)


def _parse(target: str, argv: list[str]) -> None:
    from madrl_fast import registry

    function = registry.load(target)
    if target.endswith(":build_parser"):
        function().parse_args(argv)
    else:
        function(argv)


def test_quickstart_trains_evaluates_and_films_a_pursuit_policy(tmp_path):
    quick = COMMANDS[:3]
    assert [shlex.split(c)[2] for c in quick] == [
        "madrl_fast.train",
        "madrl_fast.evaluate",
        "madrl_fast.watch",
    ], quick
    shorter = {"--time-budget": "0.05", "--episodes": "4"}  # 3 s of training, 4 episodes
    for command in quick:
        words = shlex.split(command)
        for i, word in enumerate(words[:-1]):
            if word in shorter:
                words[i + 1] = shorter[word]
        words[0] = sys.executable
        _run(words, tmp_path)
    assert (tmp_path / "runs" / "pursuit" / "learning_curve.png").exists()
    assert (tmp_path / "runs" / "pursuit" / "eval_cli.json").exists()
    assert (tmp_path / "pursuit.mp4").stat().st_size > 1000


def test_the_results_section_is_generated_from_the_results_directory():
    from madrl_fast.experiments import readme

    generated = readme.section(ROOT / "results")
    assert readme.split(README)[1] == generated, (
        "README's results section differs from results/: run python -m "
        "madrl_fast.experiments.readme"
    )
