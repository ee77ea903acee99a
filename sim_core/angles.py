"""Angle helpers (CONTROL_SPEC §1): wrapping conventions used by every law.

``wrap`` maps to (-pi, pi], ``wrap2pi`` to [0, 2pi). Both are elementwise and accept any
array shape or a Python float. ``np.mod`` is avoided on purpose: ``floor`` is several
times faster on large arrays and gives the exact half-open intervals.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

TWO_PI = 2.0 * math.pi
_INV_TWO_PI = 1.0 / TWO_PI

__all__ = ["TWO_PI", "unwrap_to", "wrap", "wrap2pi", "wrap_scalar"]


def wrap(angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Wrap an angle (rad) to (-pi, pi] (CONTROL_SPEC §1)."""
    a = np.asarray(angle_rad, dtype=np.float64)
    return a + TWO_PI * np.floor((math.pi - a) * _INV_TWO_PI)


def wrap2pi(angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Wrap an angle (rad) to [0, 2pi) (CONTROL_SPEC §1)."""
    a = np.asarray(angle_rad, dtype=np.float64)
    out = a - TWO_PI * np.floor(a / TWO_PI)
    # rounding can yield exactly 2pi for tiny negative inputs
    return np.where(out >= TWO_PI, 0.0, out)


def wrap_scalar(angle_rad: float) -> float:
    """Scalar twin of :func:`wrap` for the per-UAV code path (same interval)."""
    return angle_rad + TWO_PI * math.floor((math.pi - angle_rad) / TWO_PI)


def unwrap_to(angle_rad: ArrayLike, reference_rad: ArrayLike) -> NDArray[np.float64]:
    """Representative of ``angle_rad`` closest to ``reference_rad`` (continuous bearings, §9.2).

    Used to keep bearings continuous in time: each new sample is moved by the shortest step
    from the previous continuous value (a step of exactly pi may go either way; bearings
    move far less than that between two evaluations).
    """
    ref = np.asarray(reference_rad, dtype=np.float64)
    d = np.asarray(angle_rad, dtype=np.float64) - ref
    out: NDArray[np.float64] = ref + (d - TWO_PI * np.rint(d * _INV_TWO_PI))
    return out
