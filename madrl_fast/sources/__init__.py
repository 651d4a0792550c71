"""Sample sources: where a learner's batches come from (protocol: ``algos.base.SampleSource``).

``local.LocalSource`` steps one vector env in this process.  Every source returns a
:class:`Batch` from ``collect``.
"""

from madrl_fast.sources.batch import Batch, EpisodeStats

__all__ = ["Batch", "EpisodeStats"]
