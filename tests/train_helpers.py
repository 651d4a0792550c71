"""Building a run's two configs from one flat set of settings, for the training tests."""

from __future__ import annotations

import dataclasses
from typing import Any

from madrl_fast.algos.trpo import TRPOConfig
from madrl_fast.runner import RunConfig

RUN_FIELDS = {f.name for f in dataclasses.fields(RunConfig)}


def configs(**settings: Any) -> tuple[RunConfig, TRPOConfig]:
    """``RunConfig`` from the run's fields among ``settings``, ``TRPOConfig`` from the rest."""
    run = {k: v for k, v in settings.items() if k in RUN_FIELDS}
    learner = {k: v for k, v in settings.items() if k not in RUN_FIELDS}
    return RunConfig(**run), TRPOConfig(**learner)
