"""Fixed-step integrators as pure functions (CONTROL_SPEC §12 uses classical RK4)."""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

__all__ = ["Integrator", "euler_step", "rk4_step", "step"]

F64 = NDArray[np.float64]
Aux = TypeVar("Aux")
RatesFn = Callable[[float, F64], tuple[F64, Aux]]


class Integrator(StrEnum):
    """Names of the fixed-step schemes."""

    RK4 = "rk4"
    EULER = "euler"


def rk4_step(rates: RatesFn[Aux], t: float, y: F64, dt: float, k1: F64 | None = None) -> F64:
    """One classical Runge–Kutta step of size dt (s). ``k1`` may be passed if already known."""
    if k1 is None:
        k1 = rates(t, y)[0]
    h2 = 0.5 * dt
    k2 = rates(t + h2, y + h2 * k1)[0]
    k3 = rates(t + h2, y + h2 * k2)[0]
    k4 = rates(t + dt, y + dt * k3)[0]
    return y + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def euler_step(rates: RatesFn[Aux], t: float, y: F64, dt: float, k1: F64 | None = None) -> F64:
    """One explicit Euler step (for comparisons only)."""
    if k1 is None:
        k1 = rates(t, y)[0]
    return y + dt * k1


def step(kind: Integrator, rates: RatesFn[Aux], t: float, y: F64, dt: float, k1: F64 | None = None) -> F64:
    """Dispatch on the integrator name."""
    if kind is Integrator.RK4:
        return rk4_step(rates, t, y, dt, k1)
    return euler_step(rates, t, y, dt, k1)
