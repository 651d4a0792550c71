"""Seeds derived from a run's one seed: independent streams per purpose.

``seed_for(seed, KEY, ...)`` hashes ``(seed, KEY, ...)`` through numpy's ``SeedSequence``; each
purpose has its own key, so no two streams of a run share seeds.
"""

from __future__ import annotations

import numpy as np

TRAIN_SEED_KEY = 1  # seed_for(seed, TRAIN_SEED_KEY, iteration): the sample source's seeded resets
EVAL_SEED_KEY = 2  # seed_for(seed, EVAL_SEED_KEY): evaluation episodes never reuse training seeds
REPLAY_SEED_KEY = 3  # seed_for(seed, REPLAY_SEED_KEY): the off-policy replay's minibatch draws
WORKER_SEED_KEY = 4  # seed_for(seed, WORKER_SEED_KEY, worker, ...): PS-A3C's worker envs, draws
# The curriculum (sources.curriculum): a lesson env's resets, a trial's evaluation, the sampler.
CURRICULUM_TRAIN_KEY = 5  # seed_for(seed, CURRICULUM_TRAIN_KEY, lesson)
CURRICULUM_EVAL_KEY = 6  # seed_for(seed, CURRICULUM_EVAL_KEY, trial)
CURRICULUM_SCHEDULE_KEY = 7  # seed_for(seed, CURRICULUM_SCHEDULE_KEY)
CG_SUBSAMPLE_KEY = 8  # seed_for(seed, CG_SUBSAMPLE_KEY): PS-TRPO's --cg-subsample row draws
# seed_for(seed, RAY_SAMPLING_KEY, iteration, worker): a Ray worker's draws, sampling "independent"
RAY_SAMPLING_KEY = 9


def seed_for(seed: int, *keys: int) -> int:
    """A 64-bit seed derived from ``(seed, *keys)`` (independent streams per key)."""
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1, np.uint64)[0])
