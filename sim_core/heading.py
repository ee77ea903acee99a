"""Heading control: feedback + feed-forward with turn-rate saturation, and Summers'
explicit loiter-circle capture (CONTROL_SPEC §6, S-16/S-17).

Headings in rad from +x (east), CCW positive; rates in rad/s. Elementwise over any shape.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_core.angles import wrap

__all__ = ["LOITER", "TRACK", "heading_error", "heading_rate_command", "loiter_capture_command"]

F64 = NDArray[np.float64]
LOITER = 0
"""Loiter-capture phase: turn at the limit in the direction that shortens |psi_e|."""
TRACK = 1
"""Tracking phase: feedback + feed-forward."""


def heading_error(heading_rad: ArrayLike, desired_rad: ArrayLike) -> F64:
    """psi_e = wrap(psi - psi_d) in (-pi, pi] (§6)."""
    return wrap(np.asarray(heading_rad, dtype=np.float64) - np.asarray(desired_rad, dtype=np.float64))


def heading_rate_command(
    heading_rad: ArrayLike,
    desired_rad: ArrayLike,
    desired_rate_radps: ArrayLike,
    *,
    gain_per_s: float,
    turn_rate_max_radps: float,
) -> F64:
    """u2 = sat_{omega_max}(-k psi_e + psi_d_dot) (rad/s), §6.

    Unsaturated, ``psi_e(t) = psi_e0 e^{-k t}`` exactly.
    """
    pe = heading_error(heading_rad, desired_rad)
    u2: F64 = np.clip(-gain_per_s * pe + np.asarray(desired_rate_radps), -turn_rate_max_radps, turn_rate_max_radps)
    return u2


def loiter_capture_command(
    heading_rad: ArrayLike,
    desired_rad: ArrayLike,
    desired_rate_radps: ArrayLike,
    phase: ArrayLike,
    initial_error_sign: ArrayLike,
    *,
    gain_per_s: float,
    turn_rate_max_radps: float,
) -> tuple[F64, NDArray[np.int8]]:
    """Explicit loiter capture (§6): returns (u2 rad/s, next phase).

    Phase LOITER: ``u2 = -sign(psi_e0) omega_max`` until psi_e changes sign (it has crossed
    zero), then phase TRACK: ``u2 = sat(psi_d_dot - k psi_e)``. ``initial_error_sign`` is
    sign(psi_e0) (+1 or -1) fixed at the start of the manoeuvre.
    """
    pe = heading_error(heading_rad, desired_rad)
    sgn = np.asarray(initial_error_sign, dtype=np.float64)
    ph = np.asarray(phase)
    crossed = (pe * sgn) <= 0.0
    nxt = np.where((ph == TRACK) | crossed, TRACK, LOITER).astype(np.int8)
    track = np.clip(-gain_per_s * pe + np.asarray(desired_rate_radps), -turn_rate_max_radps, turn_rate_max_radps)
    u2 = np.where(nxt == TRACK, track, -sgn * turn_rate_max_radps)
    return u2, nxt
