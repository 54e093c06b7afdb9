"""The string options of the data preparation, one Enum each (params validation offers exactly
these). Kept apart from ``filtering`` so that reading params does not import SciPy's signal
and image packages (~0.9 s in every stage process)."""

from __future__ import annotations

from enum import Enum


class DerivativeMethod(str, Enum):
    """How ``<state>_dot_num`` is computed."""

    central = "central"  # second-order central differences (one-sided at the ends)
    savgol = "savgol"  # Savitzky-Golay derivative (local polynomial fit)
