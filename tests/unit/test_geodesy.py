"""WGS84 <-> ENU conversions."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil_gateway.world.geodesy import (
    WGS84_A_M,
    WGS84_B_M,
    EnuOrigin,
    azimuth_deg_to_yaw,
    ecef_to_geodetic,
    enu_to_geodetic,
    geodetic_to_ecef,
    geodetic_to_enu,
    yaw_to_azimuth_deg,
)

SITE = EnuOrigin(39.970, 116.316, 50.0)


def test_ecef_reference_points():
    assert np.allclose(geodetic_to_ecef(0.0, 0.0, 0.0), (WGS84_A_M, 0.0, 0.0))
    assert np.allclose(geodetic_to_ecef(90.0, 0.0, 0.0), (0.0, 0.0, WGS84_B_M), atol=1e-6)
    assert np.allclose(geodetic_to_ecef(0.0, 90.0, 100.0), (0.0, WGS84_A_M + 100.0, 0.0), atol=1e-6)


@given(
    st.floats(-89.9, 89.9),
    st.floats(-180.0, 180.0),
    st.floats(-500.0, 9000.0),
)
def test_ecef_round_trip(lat, lon, h):
    lat2, lon2, h2 = ecef_to_geodetic(*geodetic_to_ecef(lat, lon, h))
    assert lat2 == pytest.approx(lat, abs=1e-9)
    assert math.remainder(lon2 - lon, 360.0) == pytest.approx(0.0, abs=1e-9)
    assert h2 == pytest.approx(h, abs=1e-4)


def test_enu_axes_at_test_site():
    e, n, u = geodetic_to_enu(SITE.lat_deg, SITE.lon_deg, SITE.height_m, SITE)
    assert (e, n, u) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    # 0.001 deg of latitude at 40 N is about 111.03 m north (meridian arc length)
    e, n, u = geodetic_to_enu(SITE.lat_deg + 0.001, SITE.lon_deg, SITE.height_m, SITE)
    assert n == pytest.approx(111.03, abs=0.05)
    assert abs(e) < 1e-6
    # 0.001 deg of longitude: N cos(lat) pi/180e3, about 85.4 m east
    e, n, u = geodetic_to_enu(SITE.lat_deg, SITE.lon_deg + 0.001, SITE.height_m, SITE)
    assert e == pytest.approx(85.39, abs=0.05)
    assert abs(n) < 0.01


@given(st.floats(-2000, 2000), st.floats(-2000, 2000), st.floats(-50, 50))
def test_enu_round_trip(e, n, u):
    lat, lon, h = enu_to_geodetic(e, n, u, SITE)
    e2, n2, u2 = geodetic_to_enu(lat, lon, h, SITE)
    assert (e2, n2, u2) == pytest.approx((e, n, u), abs=1e-6)


def test_vectorised():
    e = np.array([0.0, 10.0, -20.0])
    lat, lon, h = enu_to_geodetic(e, np.zeros(3), np.zeros(3), SITE)
    e2, _, _ = geodetic_to_enu(lat, lon, h, SITE)
    assert np.allclose(e2, e, atol=1e-6)


def test_azimuth_conventions():
    assert yaw_to_azimuth_deg(0.0) == pytest.approx(90.0)  # facing east
    assert yaw_to_azimuth_deg(math.pi / 2) == pytest.approx(0.0)  # facing north
    assert yaw_to_azimuth_deg(-math.pi / 2) == pytest.approx(180.0)
    assert abs(azimuth_deg_to_yaw(270.0)) == pytest.approx(math.pi)  # facing west
    assert azimuth_deg_to_yaw(yaw_to_azimuth_deg(0.3)) == pytest.approx(0.3)


def test_bad_origin():
    with pytest.raises(ValueError, match="latitude"):
        EnuOrigin(95.0, 0.0)
