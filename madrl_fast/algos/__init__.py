"""Parameter-sharing learners, one file per algorithm (``trpo.py``: the TRPO update core)."""
