"""``python -m madrl_fast.bench TASK [options]`` (see :mod:`madrl_fast.bench.cli`)."""

from madrl_fast.bench.cli import main

main()
