"""Feasibility of a mission (CONTROL_SPEC §8, §4, §6).

Two outcomes per condition: a **hard error** (:class:`InfeasibleMission`, a ``ValueError``)
when the mission cannot be flown within the vehicle limits, and a **warning** when only a
conservative *sufficient* condition fails (the run may still work, e.g. CONTROL_SPEC §12 (d)).
Functions take plain numbers so they are usable without a :class:`MissionSpec`. This is the one
home of the §8 maths: :class:`~protocol.mission.MissionSpec` validates with it and so does an
agent checking its per-UAV assignment (:class:`~protocol.control.ControlParams`); it needs only
:mod:`math`, so the contract package owns it (DESIGN §2: protocol imports no project package).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = [
    "FeasibilityReport",
    "InfeasibleMission",
    "Limits",
    "alpha_max",
    "assess",
    "c_star_bound",
    "gamma_condition_margin",
    "orbit_requirements",
]


class InfeasibleMission(ValueError):
    """A mission violates a hard condition of CONTROL_SPEC §8.

    ``condition`` names the violated inequality; ``values`` holds the numbers involved.
    """

    def __init__(self, condition: str, detail: str, values: dict[str, float] | None = None):
        self.condition = condition
        self.values = dict(values or {})
        super().__init__(f"infeasible: {condition}: {detail}")


@dataclass(frozen=True)
class Limits:
    """Vehicle limits and formation speeds (m/s, rad/s, m)."""

    radius_m: float
    nominal_airspeed_mps: float
    airspeed_delta_max_mps: float
    airspeed_min_mps: float
    airspeed_max_mps: float
    turn_rate_max_radps: float


@dataclass
class FeasibilityReport:
    """Warnings (conservative sufficient conditions that fail) and derived figures."""

    warnings: list[str] = field(default_factory=list)
    figures: dict[str, float] = field(default_factory=dict)


def alpha_max(*, nominal_airspeed_mps: float, airspeed_min_mps: float, airspeed_max_mps: float) -> float:
    """alpha_max = min[(vmax/v0 - 1)/2, (1 - vmin^2/v0^2)/4] (S-50, CONTROL_SPEC §8)."""
    v0 = nominal_airspeed_mps
    return min((airspeed_max_mps / v0 - 1.0) / 2.0, (1.0 - airspeed_min_mps**2 / v0**2) / 4.0)


def c_star_bound(*, bound_mps: float, gamma: float) -> float:
    """Upper bound of c*: c* < 2 ln(2) T*/gamma (corrected S-38, §7)."""
    return 2.0 * math.log(2.0) * bound_mps / gamma


def gamma_condition_margin(
    *,
    bound_mps: float,
    gamma: float,
    kappa: float,
    initial_range_m: float,
    speed_mps: float,
    lim: Limits,
) -> float:
    """rhs - lhs of the corrected S-52 sufficient condition (§8); >= 0 means it holds.

    Returns ``-inf`` when the right-hand side is undefined (alpha too large).
    """
    v = speed_mps
    a = bound_mps / v
    s = math.sqrt(2.0 * c_star_bound(bound_mps=bound_mps, gamma=gamma))
    r0 = initial_range_m
    lhs = kappa + 2.0 * s * (s + r0) * (s + 2.0 * r0) / lim.radius_m**3
    root_arg = 4 * a * a + 8 * a + lim.airspeed_min_mps**2 / v**2
    rhs = min(lim.airspeed_max_mps / v - (1 + 2 * a), (1 + 2 * a) - math.sqrt(root_arg))
    return rhs - lhs


def orbit_requirements(t_mag_mps: float, *, speed_mps: float, lim: Limits) -> list[tuple[str, str]]:
    """Violated exact steady-orbit requirements with exact compensation (§8).

    ``N = v e_t + T``: needs ``|T| < v``, ``v + |T| <= vmax``, ``v - |T| >= vmin`` and
    ``v^2/(rd (v - |T|)) <= omega_max``. Returns (condition, numbers) pairs.
    """
    v, t = speed_mps, t_mag_mps
    out: list[tuple[str, str]] = []
    if t >= v:
        return [("|T| < v", f"|T| = {t:.3f} m/s >= v = {v:.3f} m/s")]
    if v + t > lim.airspeed_max_mps + 1e-12:
        out.append(("v + |T| <= airspeed_max", f"{v:.3f} + {t:.3f} > {lim.airspeed_max_mps:.3f} m/s"))
    if v - t < lim.airspeed_min_mps - 1e-12:
        out.append(("v - |T| >= airspeed_min", f"{v:.3f} - {t:.3f} < {lim.airspeed_min_mps:.3f} m/s"))
    turn = v * v / (lim.radius_m * (v - t))
    if turn > lim.turn_rate_max_radps + 1e-12:
        out.append(("v^2/(rd (v - |T|)) <= turn_rate_max", f"{turn:.4f} > {lim.turn_rate_max_radps:.4f} rad/s"))
    return out


def assess(
    lim: Limits,
    *,
    n_uavs: int,
    lumped_unknown_mps: tuple[float, float] = (0.0, 0.0),
    initial_ranges_m: tuple[float, ...] = (),
    adaptive: bool = False,
    bound_mps: float = 6.0,
    gamma: float = 0.01,
    kappa: float = 0.1,
    loiter_capture: bool = False,
) -> FeasibilityReport:
    """Check every §8 condition; raise :class:`InfeasibleMission` on the first hard one.

    ``lumped_unknown_mps`` is the declared truth T = V_T - W (simulated plant).
    """
    v0, dv = lim.nominal_airspeed_mps, lim.airspeed_delta_max_mps
    vmin, vmax, wmax, rd = lim.airspeed_min_mps, lim.airspeed_max_mps, lim.turn_rate_max_radps, lim.radius_m
    if vmin >= vmax:
        raise InfeasibleMission(
            "airspeed_min_mps < airspeed_max_mps", f"{vmin} >= {vmax} m/s", {"vmin": vmin, "vmax": vmax}
        )
    if vmin >= v0 - dv:
        raise InfeasibleMission(
            "airspeed_min_mps < nominal_airspeed_mps - airspeed_delta_max_mps",
            f"{vmin} >= {v0} - {dv} = {v0 - dv} m/s",
            {"vmin": vmin, "v0": v0, "dV": dv},
        )
    if v0 + dv > vmax:
        raise InfeasibleMission(
            "nominal_airspeed_mps + airspeed_delta_max_mps <= airspeed_max_mps",
            f"{v0} + {dv} = {v0 + dv} > {vmax} m/s",
            {"vmax": vmax, "v0": v0, "dV": dv},
        )
    if (v0 + dv) / rd > wmax:
        raise InfeasibleMission(
            "(nominal_airspeed_mps + airspeed_delta_max_mps)/standoff_radius_m <= turn_rate_max_radps",
            f"on-circle turn rate ({v0} + {dv})/{rd} = {(v0 + dv) / rd:.4f} > {wmax} rad/s",
            {"turn_rate": (v0 + dv) / rd, "turn_rate_max": wmax},
        )
    rep = FeasibilityReport()
    tx, ty = lumped_unknown_mps
    t_mag = math.hypot(tx, ty)
    rep.figures["lumped_unknown_mps"] = t_mag
    if t_mag > 0:
        for cond, nums in orbit_requirements(t_mag, speed_mps=v0, lim=lim):
            raise InfeasibleMission(cond, f"target velocity minus wind: {nums} (CONTROL_SPEC §8)")
    if adaptive:
        if max(abs(tx), abs(ty)) >= bound_mps:
            raise InfeasibleMission(
                "max(|T_x|, |T_y|) < adaptive.bound_mps",
                f"T = ({tx:.3f}, {ty:.3f}) m/s is outside the estimator box T* = {bound_mps} (S-22)",
                {"Tx": tx, "Ty": ty, "T*": bound_mps},
            )
        worst = math.sqrt(2.0) * bound_mps
        for cond, nums in orbit_requirements(worst, speed_mps=v0, lim=lim):
            raise InfeasibleMission(
                f"adaptive.bound_mps: {cond} for the worst T in the box (|T| = sqrt(2) T*)",
                f"T* = {bound_mps} m/s: {nums} (CONTROL_SPEC §8)",
                {"T*": bound_mps},
            )
        a, amax = bound_mps / v0, alpha_max(nominal_airspeed_mps=v0, airspeed_min_mps=vmin, airspeed_max_mps=vmax)
        rep.figures["alpha"], rep.figures["alpha_max"] = a, amax
        if a >= amax:
            rep.warnings.append(
                f"alpha = T*/v0 = {a:.4f} >= alpha_max = {amax:.4f} (S-50): the sufficient airspeed "
                "bound of §8 does not hold; check airspeed in simulation"
            )
        else:
            r0 = max(max(initial_ranges_m, default=rd), rd)
            margin = gamma_condition_margin(
                bound_mps=bound_mps, gamma=gamma, kappa=kappa, initial_range_m=r0, speed_mps=v0, lim=lim
            )
            rep.figures["gamma_condition_margin"] = margin
            if margin < 0:
                rep.warnings.append(
                    f"corrected S-52 sufficient condition on gamma fails by {-margin:.4f} "
                    f"(gamma = {gamma}); it is very conservative, check airspeed in simulation"
                )
        if n_uavs > 1 and dv > 0:
            for cond, nums in orbit_requirements(worst, speed_mps=v0 + dv, lim=lim) + orbit_requirements(
                worst, speed_mps=v0 - dv, lim=lim
            ):
                rep.warnings.append(f"spacing worst case (v = v0 +/- dV, |T| = sqrt(2) T*): {cond}: {nums}")
    elif t_mag > 0:
        rep.warnings.append(
            f"|T| = {t_mag:.2f} m/s with adaptation off: expect a radius ripple of about "
            f"{t_mag * rd / (math.sqrt(2) * v0):.1f} m (CONTROL_SPEC §12 (d))"
        )
    if n_uavs > 1 and dv > 0 and t_mag > 0:
        for cond, nums in orbit_requirements(t_mag, speed_mps=v0 + dv, lim=lim) + orbit_requirements(
            t_mag, speed_mps=v0 - dv, lim=lim
        ):
            rep.warnings.append(f"spacing worst case (v = v0 +/- dV): {cond}: {nums}")
    vfast = v0 + dv
    if 4.0 * v0 / rd > wmax:
        rep.warnings.append(
            f"4 v0/rd = {4 * v0 / rd:.4f} > turn_rate_max = {wmax} rad/s: the field is not "
            "guaranteed flyable from every start (CONTROL_SPEC §4, sufficient condition)"
        )
    if loiter_capture:
        rho = vfast / wmax
        for r0 in initial_ranges_m:
            if r0 - 2.0 * rho <= 0 or math.sqrt(2.0) * vfast / (r0 - 2.0 * rho) >= wmax:
                rep.warnings.append(
                    f"loiter capture from r0 = {r0:.1f} m: sup|psi_d_dot| bound is not below "
                    f"turn_rate_max (needs r0 - 2 rho_min > sqrt(2) u1/omega_max, CONTROL_SPEC §6)"
                )
                break
    return rep
