"""bench/control.py's pure parts: the stub host's spliced states decode, the tick figures parse."""

from __future__ import annotations

from types import ModuleType

from protocol import UavState, decode


def test_the_stub_states_splice_into_valid_uav_states(control: ModuleType) -> None:
    a, b, c = control._state_parts("m0-u1", [2300.0, -5.0], None, None)
    st = decode(a + b"42" + b + b"1700000000000000000" + c, UavState)
    assert (st.uav_id, st.seq, st.stamp_ns, st.mode, st.mission_id) == ("m0-u1", 42, 1700000000000000000, "idle", None)
    a, b, c = control._state_parts("m0-u1", [2300.0, -5.0], "m-0123456789ab", 3)
    st = decode(a + b"7" + b + b"1700000000000000001" + c, UavState)
    assert (st.mode, st.mission_id, st.slot, st.x_m, st.y_m) == ("tracking", "m-0123456789ab", 3, 2300.0, -5.0)


def test_tick_figures_come_from_the_recent_quantiles_and_are_none_without_them(control: ModuleType) -> None:
    m = {
        'manager_tick_recent_seconds{quantile="0.5"}': 0.0021,
        'manager_tick_recent_seconds{quantile="0.99"}': 0.0456,
        'manager_tick_recent_seconds{quantile="1"}': 0.09,
        "manager_tick_max_seconds": 0.25,
    }
    assert control._ticks(m) == {"p50_ms": 2.1, "p99_ms": 45.6, "max_ms": 90.0, "lifetime_max_ms": 250.0}
    old = control._ticks({"manager_tick_max_seconds": 12.5})  # a station without the quantiles (A/B)
    assert old == {"p50_ms": None, "p99_ms": None, "max_ms": None, "lifetime_max_ms": 12500.0}
