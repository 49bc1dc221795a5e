"""The optimiser's error type."""

from __future__ import annotations


class TrainingError(RuntimeError):
    """The optimisation cannot start or continue (bad data, diverged, ...)."""
