"""The one telemetry column order (protocol.telemetry) and everything that must follow it."""

from __future__ import annotations

import dataclasses

import msgspec

from protocol.messages import UavState
from protocol.telemetry import TELEMETRY_COLUMNS


def test_the_columns_are_the_uav_state_fields_and_received_ns() -> None:
    fields = {f.name for f in msgspec.structs.fields(UavState)} - {"v"}  # the envelope's wire version
    assert set(TELEMETRY_COLUMNS) == fields | {"received_ns"}
    assert len(TELEMETRY_COLUMNS) == len(set(TELEMETRY_COLUMNS)) == 21
    assert TELEMETRY_COLUMNS[:6] == ("mission_id", "uav_id", "seq", "t_s", "stamp_ns", "received_ns")


def test_the_store_follows_the_one_order() -> None:
    from server.store import TelemetrySample, repo
    from server.store.models import Telemetry

    assert repo.TELEMETRY_COLUMNS is TELEMETRY_COLUMNS
    assert tuple(c.name for c in Telemetry.__table__.columns if c.name != "id") == TELEMETRY_COLUMNS
    assert tuple(f.name for f in dataclasses.fields(TelemetrySample)) == TELEMETRY_COLUMNS
    state = UavState(uav_id="uav-1", seq=3, t_s=1.5, stamp_ns=10, x_m=1.0, y_m=2.0, z_m=3.0, heading_rad=0.5,
                     airspeed_mps=18.0, turn_rate_radps=0.1, vx_mps=4.0, vy_mps=5.0, mode="track", slot=2,
                     estimate_x_mps=0.25, estimate_y_mps=-0.5, range_m=300.0, bearing_rad=1.0)  # fmt: skip
    row = repo.telemetry_row(state, received_ns=11, mission_id="m-1")
    assert tuple(row) == TELEMETRY_COLUMNS
    assert repo.telemetry_values(state, received_ns=11, mission_id="m-1") == tuple(row.values())
