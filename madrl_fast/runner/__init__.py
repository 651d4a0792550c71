"""The runner: everything a training run needs that no algorithm owns.

=================  ===========================================================================
``config``         ``RunConfig`` (task, envs, seed, iterations, budget, run dir, evaluation)
``loop``           ``train(run, learner_config)``: the loop, checkpoints, resume, ``load_run``
``files``          atomic writes, checkpoints, JSON
``metrics``        ``metrics.csv``, TensorBoard scalars, progress lines
``plot``           the learning-curve PNG
``cli``            the generated command line of ``python -m madrl_fast.train``
``evaluate_cli``   ``python -m madrl_fast.evaluate RUN_DIR``
=================  ===========================================================================
"""

from madrl_fast.runner.config import RunConfig
from madrl_fast.runner.loop import load_run, train

__all__ = ["RunConfig", "load_run", "train"]
