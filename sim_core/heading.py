"""Heading control: feedback + feed-forward with turn-rate saturation, and Summers'
explicit loiter-circle capture (CONTROL_SPEC §6, S-16/S-17).

The one implementation of the §6 law, used by the offline closed loop, the onboard
controller and the agents' return-home flight. Headings in rad from +x (east), CCW
positive; rates in rad/s. State arrays (heading, desired heading and rate, phase, sign) come
positionally and broadcast elementwise over any leading batch shape, e.g. ``(n,)`` for a
fleet or ``(batch, n)`` for a Monte Carlo run; gains and limits are keyword-only and may be
floats or per-UAV arrays that broadcast against the state (batched limits).
:func:`heading_rate_command_scalar` is the per-UAV twin for the plain-Python loop
(:mod:`sim_core.scalar_loop`); the tests hold the two to the same numbers.

Usage::

    u2 = heading_rate_command(psi_rad, psi_d_rad, psi_d_dot_radps, gain_per_s=0.5, turn_rate_max_radps=w_max)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim_core.angles import wrap, wrap_scalar

__all__ = [
    "LOITER",
    "TRACK",
    "heading_error",
    "heading_rate_command",
    "heading_rate_command_scalar",
    "loiter_capture_command",
    "phase_rate_command",
]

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
    gain_per_s: ArrayLike,
    turn_rate_max_radps: ArrayLike,
) -> F64:
    """u2 = sat_{omega_max}(-k psi_e + psi_d_dot) (rad/s), §6.

    ``gain_per_s`` (k, 1/s) and ``turn_rate_max_radps`` (omega_max, rad/s, > 0) are floats
    or arrays broadcasting against the state, e.g. one limit per UAV of shape ``(n,)``.
    Unsaturated, ``psi_e(t) = psi_e0 e^{-k t}`` exactly.
    """
    pe = heading_error(heading_rad, desired_rad)
    w_max = np.asarray(turn_rate_max_radps, dtype=np.float64)
    u2: F64 = np.clip(-np.asarray(gain_per_s) * pe + np.asarray(desired_rate_radps), -w_max, w_max)
    return u2


def phase_rate_command(
    heading_rad: ArrayLike,
    desired_rad: ArrayLike,
    desired_rate_radps: ArrayLike,
    phase: ArrayLike,
    initial_error_sign: ArrayLike,
    *,
    gain_per_s: ArrayLike,
    turn_rate_max_radps: ArrayLike,
) -> F64:
    """u2 (rad/s) in a given capture phase (§6): LOITER turns at ``-sign(psi_e0) omega_max``,
    TRACK flies :func:`heading_rate_command`. The phase is not advanced here: a closed loop
    decides the switch at a step boundary (:func:`loiter_capture_command` does both)."""
    track = heading_rate_command(
        heading_rad, desired_rad, desired_rate_radps, gain_per_s=gain_per_s, turn_rate_max_radps=turn_rate_max_radps
    )
    loiter = -np.asarray(initial_error_sign, dtype=np.float64) * np.asarray(turn_rate_max_radps, dtype=np.float64)
    u2: F64 = np.where(np.asarray(phase) == TRACK, track, loiter)
    return u2


def loiter_capture_command(
    heading_rad: ArrayLike,
    desired_rad: ArrayLike,
    desired_rate_radps: ArrayLike,
    phase: ArrayLike,
    initial_error_sign: ArrayLike,
    *,
    gain_per_s: ArrayLike,
    turn_rate_max_radps: ArrayLike,
) -> tuple[F64, NDArray[np.int8]]:
    """Explicit loiter capture (§6): returns (u2 rad/s, next phase).

    Phase LOITER: ``u2 = -sign(psi_e0) omega_max`` until psi_e changes sign (it has crossed
    zero), then phase TRACK: ``u2 = sat(psi_d_dot - k psi_e)``. ``initial_error_sign`` is
    sign(psi_e0) (+1 or -1) fixed at the start of the manoeuvre.
    """
    pe = heading_error(heading_rad, desired_rad)
    sgn = np.asarray(initial_error_sign, dtype=np.float64)
    crossed = (pe * sgn) <= 0.0
    nxt = np.where((np.asarray(phase) == TRACK) | crossed, TRACK, LOITER).astype(np.int8)
    u2 = phase_rate_command(
        heading_rad,
        desired_rad,
        desired_rate_radps,
        nxt,
        sgn,
        gain_per_s=gain_per_s,
        turn_rate_max_radps=turn_rate_max_radps,
    )
    return u2, nxt


def heading_rate_command_scalar(
    heading_rad: float,
    desired_rad: float,
    desired_rate_radps: float,
    phase: int = TRACK,
    initial_error_sign: float = 0.0,
    *,
    gain_per_s: float,
    turn_rate_max_radps: float,
) -> float:
    """Per-UAV twin of :func:`phase_rate_command` on Python floats (same numbers, no numpy call)."""
    if phase != TRACK:
        return -initial_error_sign * turn_rate_max_radps
    u2 = -gain_per_s * wrap_scalar(heading_rad - desired_rad) + desired_rate_radps
    return min(max(u2, -turn_rate_max_radps), turn_rate_max_radps)
