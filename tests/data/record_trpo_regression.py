"""Records ``tests/data/trpo_regression.json`` with the trainer of another checkout.

    git worktree add /tmp/presplit 823f682 && make -C /tmp/presplit
    python tests/data/record_trpo_regression.py /tmp/presplit tests/data/trpo_regression.json

Every case of the existing file is run by ``trpo_regression_child.py`` on the checkout given,
with the pinned numerics of the test, and the file is rewritten with what it printed.  A third
argument, a comma-separated list of substrings (``gru``), re-records only the cases whose name
contains one of them and keeps the others as they are.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))
from tests.test_trpo_regression import PINNED_NUMERICS  # noqa: E402


def main(checkout: str, out: str, only: str | None = None) -> None:
    recorded = json.loads(Path(out).read_text())
    cases = sorted(recorded)
    if only is not None:
        cases = [case for case in cases if any(part in case for part in only.split(","))]
        if not cases:
            raise SystemExit(f"no case of {out} matches {only!r}")
    env = {**os.environ, **PINNED_NUMERICS, "PYTHONPATH": str(Path(checkout).resolve())}
    for case in cases:
        with tempfile.TemporaryDirectory() as tmp:
            done = subprocess.run(
                [sys.executable, str(HERE / "trpo_regression_child.py"), case, f"{tmp}/run"],
                env=env, cwd=checkout, capture_output=True, text=True, check=True,
            )  # fmt: skip
        recorded[case] = json.loads(done.stdout.strip().splitlines()[-1])
        print(f"recorded {case}", flush=True)
    Path(out).write_text(json.dumps(dict(sorted(recorded.items())), indent=2) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:4])
