"""CONTROL_SPEC §2: the constant-velocity track p(t) = p(t0) + V (t - t0) and the airspeed limits (S-2)."""

import numpy as np
import pytest

from sim_core.kinematics import airspeed_command, track_position


def test_track_position_floats_stay_floats() -> None:
    x, y = track_position(10.0, position_m=(100.0, -50.0), velocity_mps=(5.0, -3.0))
    assert (x, y) == (150.0, -80.0) and type(x) is float and type(y) is float
    # from a sample at t0 = 4 s, back to mission time 0 and forward to 6 s
    assert track_position(0.0, position_m=(20.0, 8.0), velocity_mps=(5.0, 2.0), t0_s=4.0) == (0.0, 0.0)
    assert track_position(6.0, position_m=(20.0, 8.0), velocity_mps=(5.0, 2.0), t0_s=4.0) == (30.0, 12.0)


@pytest.mark.parametrize("shape", [(1,), (4,), (1000,), (10, 5)])
def test_track_position_broadcasts_per_vehicle_tracks_and_times(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(shape[-1])
    px, py, vx, vy, t0 = (rng.uniform(-100, 100, shape[-1]) for _ in range(5))
    t = rng.uniform(0, 500, shape)
    x, y = track_position(t, position_m=(px, py), velocity_mps=(vx, vy), t0_s=t0)
    assert np.shape(x) == np.shape(y) == shape
    for idx in np.ndindex(shape):
        j = idx[-1]
        assert x[idx] == px[j] + vx[j] * (t[idx] - t0[j]) and y[idx] == py[j] + vy[j] * (t[idx] - t0[j])


@pytest.mark.parametrize("shape", [(1,), (4,), (1000,), (10, 5)])
def test_airspeed_command_with_per_uav_limits(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(7 + shape[-1])
    n = shape[-1]
    vmin, vmax = rng.uniform(8, 14, n), rng.uniform(24, 32, n)
    demand = rng.uniform(0, 40, shape)
    u1, clipped = airspeed_command(demand, airspeed_min_mps=vmin, airspeed_max_mps=vmax)
    assert u1.shape == clipped.shape == shape
    lo, hi = np.broadcast_to(vmin, shape), np.broadcast_to(vmax, shape)
    inside = (demand >= lo) & (demand <= hi)
    assert np.array_equal(u1[inside], demand[inside]) and not clipped[inside].any()
    assert np.array_equal(u1[demand < lo], lo[demand < lo]) and np.array_equal(u1[demand > hi], hi[demand > hi])
    assert clipped[~inside].all()
