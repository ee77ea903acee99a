"""The predicted spacing convergence against the closed-loop simulator (docs/control_laws.md
"Predicted convergence"): ring and chain, n = 3..12, ``skyring.offline.simulate_spec`` (what
``skyring sim`` runs) at dt = 0.1 s.

Starts: r0 = 1.5 rd, bearings even +/- 25 deg (seeded by n), headings tangent, paper gains
(v0 = 20, dV = 5, rd = 300). The prediction agreed to within 3 % at every n; the test claims
+/- 20 %, the margin docs/control_laws.md states for such starts (the capture phase is modelled by
the ideal field at v0, which the spacing law and the heading loop bend)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.mission import MissionSpec
from protocol.presets import load_preset
from server.services.convergence import predicted_convergence
from skyring.offline import simulate_spec

pytestmark = pytest.mark.timeout(900)
TOLERANCE = 0.20


def _spec(architecture: str, n: int) -> MissionSpec:
    base = load_preset("paper-4uav-ring").model_dump()
    rng = np.random.default_rng(n)
    uavs = []
    for i in range(n):
        b = 2 * math.pi * i / n + math.radians(float(rng.uniform(-25, 25)))
        uavs.append({"id": f"u{i}", "position_m": [450 * math.cos(b), 450 * math.sin(b)],
                     "heading_rad": b + math.pi / 2, "altitude_m": 100 + 10 * i})  # fmt: skip
    ordering = "ccw" if architecture == "ring" else "as_listed"
    return MissionSpec.model_validate({**base, "name": f"{architecture}-{n}", "architecture": architecture,
                                       "ordering": ordering, "uavs": uavs})  # fmt: skip


@pytest.mark.parametrize("architecture", ["ring", "chain"])
def test_prediction_is_within_20_percent_of_the_simulated_settle_time(architecture: str) -> None:
    ratios = {}
    for n in range(3, 13):
        spec = _spec(architecture, n)
        pred = predicted_convergence(spec)
        assert pred is not None and pred["n"] == n and pred["stationary_target"] is True
        run = simulate_spec(spec, duration_s=1.3 * pred["total_s"] + 60, dt_s=0.1, record_every=10)
        settle = run.metrics[0].spacing_settle_s
        assert settle is not None, (n, pred)
        ratios[n] = pred["total_s"] / settle
    print(architecture, {n: round(r, 3) for n, r in ratios.items()})
    assert all(abs(r - 1) <= TOLERANCE for r in ratios.values()), ratios
