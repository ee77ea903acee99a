"""CONTROL_SPEC §3–§4: field, phi, desired heading and its exact rate."""

import math

import numpy as np
import pytest

from sim_core.guidance import (
    desired_heading,
    desired_heading_rate,
    desired_heading_rate_along_field,
    desired_heading_rate_with_error,
    guidance_polar,
    guidance_velocity,
    phi_angle,
)

RD = 300.0


@pytest.mark.parametrize("shape", [(), (4,), (1000,), (10, 4)])
def test_field_speed_equals_v_for_any_batch_shape(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(-3000, 3000, shape)
    y = rng.uniform(-3000, 3000, shape)
    fx, fy = guidance_velocity(x, y, radius_m=RD, speed_mps=20.0)
    assert fx.shape == np.shape(x)
    assert np.allclose(np.hypot(fx, fy), 20.0, rtol=1e-13)


def test_polar_form_matches_cartesian_and_circulation_is_ccw() -> None:
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-2000, 2000, (2, 500))
    fx, fy = guidance_velocity(x, y, radius_m=RD, speed_mps=20.0)
    r, th = np.hypot(x, y), np.arctan2(y, x)
    rdot, rthdot = guidance_polar(r, radius_m=RD, speed_mps=20.0)
    assert np.allclose(fx * np.cos(th) + fy * np.sin(th), rdot, atol=1e-12)
    assert np.allclose(-fx * np.sin(th) + fy * np.cos(th), rthdot, atol=1e-12)
    assert np.all(rthdot > 0)
    # r moves toward rd from both sides (E3)
    assert np.all(np.sign(rdot) == -np.sign(r - RD))
    # on the circle thetadot = v/rd
    assert guidance_polar(RD, radius_m=RD, speed_mps=20.0)[1] / RD == pytest.approx(20.0 / RD)


def test_phi_and_desired_heading_identity() -> None:
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-2000, 2000, (2, 500))
    r, th = np.hypot(x, y), np.arctan2(y, x)
    ph = phi_angle(r, radius_m=RD)
    assert np.allclose(np.cos(ph), (r**2 - RD**2) / (r**2 + RD**2), atol=1e-14)
    assert float(phi_angle(RD, radius_m=RD)) == pytest.approx(math.pi / 2)
    psi_d = desired_heading(x, y, radius_m=RD)
    d = np.angle(np.exp(1j * (psi_d - (th - ph + math.pi))))
    assert np.max(np.abs(d)) < 1e-12


def _fd_heading_rate(x: float, y: float, vx: float, vy: float, h: float = 1e-6) -> float:
    a = desired_heading(x + h * vx, y + h * vy, radius_m=RD)
    b = desired_heading(x - h * vx, y - h * vy, radius_m=RD)
    return float(np.angle(np.exp(1j * (a - b)))) / (2 * h)


def test_general_heading_rate_matches_finite_difference() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        x, y = rng.uniform(-2000, 2000, 2)
        if math.hypot(x, y) < 20:
            continue
        vx, vy = rng.uniform(-30, 30, 2)
        exact = float(desired_heading_rate(x, y, vx, vy, radius_m=RD))
        assert exact == pytest.approx(_fd_heading_rate(x, y, vx, vy), rel=1e-6, abs=1e-9)


def test_special_cases_agree_with_general_form() -> None:
    rng = np.random.default_rng(4)
    r = rng.uniform(50, 3000, 300)
    th = rng.uniform(-math.pi, math.pi, 300)
    pe = rng.uniform(-math.pi, math.pi, 300)
    x, y = r * np.cos(th), r * np.sin(th)
    psi = desired_heading(x, y, radius_m=RD) + pe
    u1 = 20.0
    general = desired_heading_rate(x, y, u1 * np.cos(psi), u1 * np.sin(psi), radius_m=RD)
    assert np.allclose(desired_heading_rate_with_error(r, pe, radius_m=RD, airspeed_mps=u1), general, atol=1e-12)
    along = desired_heading_rate(x, y, *guidance_velocity(x, y, radius_m=RD, speed_mps=u1), radius_m=RD)
    assert np.allclose(desired_heading_rate_along_field(r, radius_m=RD, airspeed_mps=u1), along, atol=1e-12)
    # bound |psi_d_dot| <= (u1/r) sqrt(1 + sin^2 phi) (§4)
    ph = phi_angle(r, radius_m=RD)
    assert np.all(np.abs(general) <= u1 / r * np.sqrt(1 + np.sin(ph) ** 2) + 1e-12)
    # along the field: 4 u1/rd as r -> 0, u1/rd on the circle
    assert float(desired_heading_rate_along_field(RD, radius_m=RD, airspeed_mps=u1)) == pytest.approx(u1 / RD)
    assert float(desired_heading_rate_along_field(1e-6, radius_m=RD, airspeed_mps=u1)) == pytest.approx(4 * u1 / RD)
