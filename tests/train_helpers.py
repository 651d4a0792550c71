"""Building a run's two configs from one flat set of settings, for the training tests."""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from madrl_fast.algos.base import ALGOS, LearnerConfig, learner_class
from madrl_fast.algos.trpo import TRPOConfig
from madrl_fast.runner import RunConfig

RUN_FIELDS = {f.name for f in dataclasses.fields(RunConfig)}


def learner_configs(config_class: type[LearnerConfig], **settings: Any) -> tuple[RunConfig, Any]:
    """``RunConfig`` (its ``algo`` the one of ``config_class``) from the run's fields among
    ``settings``, ``config_class`` from the rest."""
    algo = next(a for a in ALGOS if learner_class(a).config_class is config_class)
    run = {"algo": algo} | {k: v for k, v in settings.items() if k in RUN_FIELDS}
    learner = {k: v for k, v in settings.items() if k not in RUN_FIELDS}
    return RunConfig(**run), config_class(**learner)


def configs(**settings: Any) -> tuple[RunConfig, TRPOConfig]:
    """``learner_configs`` of PS-TRPO."""
    return learner_configs(TRPOConfig, **settings)


def assert_same_state(a: Any, b: Any) -> None:
    """Nested dicts / lists of tensors and scalars, compared exactly."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            assert_same_state(a[key], b[key])
    elif isinstance(a, list | tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same_state(x, y)
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b)
    else:
        assert a == b
