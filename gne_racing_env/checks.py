"""Argument checks shared by every layer: one message format for bad numbers.

Each check returns the value converted (``int`` / ``float``) or raises ``ValueError``
naming the argument, so that a bad input fails at the call that received it, never
deep inside a solver.
"""
from __future__ import annotations

import numbers

import numpy as np


def positive_int(name: str, value) -> int:
    """``value`` as an ``int`` >= 1 (an integral number, not a bool), else ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value) \
            or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def positive_float(name: str, value) -> float:
    """``value`` as a finite ``float`` > 0, else ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number (finite, > 0), got {value!r}")
    return float(value)
