"""The project's benchmark: throughput of the batched envs, and how they compare to PettingZoo.

Speed targets are shown by this command, never asserted by timed tests.  Usage::

    python -m madrl_fast.bench pursuit                      # sweep --num-envs x --num-threads
    python -m madrl_fast.bench pursuit --vs-pettingzoo      # + PettingZoo's pursuit_v5, ratios
    python -m madrl_fast.bench pursuit --large --memory     # + paper's large task, RSS growth
    python -m madrl_fast.bench pursuit --quick --json out.json   # CI-sized run, results as JSON
    python -m madrl_fast.bench waterworld --vs-pettingzoo --pz-waterworld-path DIR
    python -m madrl_fast.bench multiant                     # + env vs bare mujoco.batch.Batch
                                                            #   and a per-env MjData loop
    python -m madrl_fast.bench multiwalker --vs-pettingzoo  # + multiwalker_v9, kernel profile
    python -m madrl_fast.bench train --algo trpo --env pursuit   # the whole training loop and
                                                            #   its breakdown (bench.train)

Measurements (all actions are pre-drawn before timing; warm-up steps are not timed):

* sweep: agent-steps/s = env steps x num_envs x n_agents / seconds, per (num_envs, num_threads);
* ``--vs-pettingzoo``: PettingZoo's ``parallel_env`` on the same configuration, and the ratio of
  ours (one thread; num_envs = 1 and the best single-thread num_envs; the best of each larger
  thread count) over it;
* ``--large``: the paper's large variant, ms per env step on one thread, and µs per agent-step
  of the large and the default config (at the sweep's best single-thread num_envs) with their
  ratio, from ``--large-rounds`` alternating timings of the two, best of each (and PettingZoo's
  ms per env step, for a handful of steps, with ``--vs-pettingzoo``);
* ``--memory``: resident set size before and after ~one million env steps;
* the task's hooks: a kernel profile (Multi-Walker: shares of a step spent in Box2D's world
  step, the lidar ray casts, world rebuilds and the rest of the kernel, 1 thread) and a physics
  comparison (Multi-Ant: the env against bare ``mujoco.batch.Batch`` and a per-env loop).

Waterworld's counterpart, ``waterworld_v4``, left PettingZoo after 1.25.0 (and needs
``pymunk<7``), so it cannot share an interpreter with the installed PettingZoo: it runs in a
subprocess whose ``PYTHONPATH`` starts with a directory holding that release, given by
``--pz-waterworld-path DIR`` or ``$MADRL_PZ_WATERWORLD_PATH`` and made with::

    python -m pip install --no-deps --target DIR "pettingzoo==1.25.0" "pymunk>=6,<7"

(numpy, gymnasium, cffi, pygame and scipy come from this interpreter).  Its ratio is throughput
on equal agent and object counts only: v4 is a physics-engine rewrite with other semantics.

The per-task data lives in :mod:`madrl_fast.registry`: ``TaskSpec.bench`` (default and large
configs, default preset, large target, the ``kernel_profile`` and ``physics_comparison``
hooks), ``TaskSpec.pettingzoo`` (the counterpart) and ``TaskSpec.presets``.  Modules:

* :mod:`~madrl_fast.bench.cli`: the options (:class:`BenchOptions`), the parser, :func:`run`;
* :mod:`~madrl_fast.bench.suite`: the sections (sweep, ratios, large rounds, hooks, memory);
* :mod:`~madrl_fast.bench.measure`: the timings of our envs and of a PettingZoo env;
* :mod:`~madrl_fast.bench.counterpart`: building and timing the PettingZoo counterpart;
* :mod:`~madrl_fast.bench.report`: every printed line;
* :mod:`~madrl_fast.bench.profiles`, :mod:`~madrl_fast.bench.multiant`: the tasks' hooks;
* :mod:`~madrl_fast.bench.train`: the training loop's throughput and breakdown (``train``).

``run(argv)`` returns every result as a dict.  Importing this package imports neither torch nor
MuJoCo (only Multi-Ant's physics comparison does, when it runs).
"""

from __future__ import annotations

from madrl_fast.bench.cli import BenchOptions, benchmark, main, run

__all__ = ["BenchOptions", "benchmark", "main", "run"]
