"""The DESIGN §8 metrics object, shared by ``skyring sim`` and ``skyring swarm``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sim_core.metrics import RunMetrics

__all__ = ["metrics_payload"]


def _r6(x: float | None) -> float | None:
    return None if x is None else round(x, 6)


def metrics_payload(
    m: RunMetrics,
    slot_ids: Sequence[str],
    *,
    final_radius_m: Sequence[float],
    final_airspeed_mps: Sequence[float],
    estimate_mps: Sequence[tuple[float, float]],
) -> dict[str, Any]:
    """DESIGN §8 keys plus ``slot_order``; ``per_uav`` in slot order."""
    return {
        "converged": m.converged,
        "radius_settle_s": _r6(m.radius_settle_s),
        "spacing_settle_s": _r6(m.spacing_settle_s),
        "final_radius_error_max_m": m.final_radius_error_max_m,
        "final_spacing_error_max_deg": m.final_spacing_error_max_deg,
        "airspeed_range_mps": [round(v, 6) for v in m.airspeed_range_mps],
        "turn_rate_max_abs_radps": round(m.turn_rate_max_abs_radps, 6),
        "constraint_violations": m.constraint_violations,
        "min_separation_m": _r6(m.min_separation_m),
        "final_gaps_deg": [round(g, 6) for g in m.final_gaps_deg],
        "slot_order": list(slot_ids),
        "per_uav": [
            {
                "id": uid,
                "final_radius_m": round(float(final_radius_m[i]), 9),
                "final_airspeed_mps": round(float(final_airspeed_mps[i]), 9),
                "estimate_mps": [round(float(estimate_mps[i][0]), 9), round(float(estimate_mps[i][1]), 9)],
            }
            for i, uid in enumerate(slot_ids)
        ],
    }
