"""Vectorised environments over the native kernels, and the PettingZoo adapter."""
