"""State estimator: INS frame conventions to x (10,), yaw unwrapping, wheel poses to track width."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil_gateway.estimation.estimator import (
    InsSample,
    StateEstimator,
    body_velocity,
    wheel_poses_from_legs,
    yaw_from_azimuth,
)

R_EARTH = 6378137.0


def _flat(lat_deg, lon_deg, h):  # a simple equirectangular local frame around (0, 0) for the test
    return math.radians(lon_deg) * R_EARTH, math.radians(lat_deg) * R_EARTH


@pytest.mark.parametrize(("az_deg", "psi_deg"), [(0, 90), (90, 0), (180, -90), (270, 180), (45, 45)])
def test_yaw_from_azimuth(az_deg, psi_deg):
    assert math.isclose(
        math.remainder(yaw_from_azimuth(math.radians(az_deg)) - math.radians(psi_deg), 2 * math.pi),
        0.0,
        abs_tol=1e-12,
    )


def test_body_velocity_of_forward_motion_heading_north_east():
    psi = math.radians(45)
    v = 2.0
    vx, vy = body_velocity(v * math.sin(psi), v * math.cos(psi), psi)
    assert math.isclose(vx, v) and abs(vy) < 1e-12
    vx, vy = body_velocity(1.0, 0.0, 0.0)  # heading east, moving north: sideways to the left
    assert abs(vx) < 1e-12 and math.isclose(vy, 1.0)


def test_state_from_ins_and_drives():
    est = StateEstimator(_flat, nominal_track_m=1.2)
    with pytest.raises(RuntimeError):
        est.state()
    az = math.radians(80.0)  # psi = 10 deg
    est.on_ins(
        InsSample(
            0.0,
            math.degrees(2.0 / R_EARTH),
            math.degrees(1.0 / R_EARTH),
            50.0,
            0.1,
            1.0,
            az,
            math.radians(5.0),
        )
    )
    for i, w in enumerate([9.0, 9.1, 9.2, 9.3]):
        est.on_wheel_speed(i, w)
    x = est.state()
    assert x.shape == (10,)
    np.testing.assert_allclose(x[:3], [1.0, 2.0, math.radians(10.0)], atol=1e-9)
    psi = math.radians(10.0)
    np.testing.assert_allclose(
        x[3:5], [math.cos(psi) + 0.1 * math.sin(psi), -math.sin(psi) + 0.1 * math.cos(psi)]
    )
    assert math.isclose(x[5], -math.radians(5.0))  # azimuth rate is clockwise: yaw rate is its negative
    np.testing.assert_allclose(x[6:], [9.0, 9.1, 9.2, 9.3])


def test_yaw_rate_from_azimuth_difference_when_no_rate_and_unwrap_across_pi():
    est = StateEstimator(_flat, nominal_track_m=1.2)
    est.set_initial_yaw(math.radians(175.0))
    est.on_ins(InsSample(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, math.radians(-85.0 + 360.0)))  # psi = 175 deg
    assert math.isclose(est.state()[2], math.radians(175.0))
    est.on_ins(InsSample(0.1, 0.0, 0.0, 0.0, 0.0, 0.0, math.radians(-95.0 + 360.0)))  # psi = 185 deg
    x = est.state()
    assert math.isclose(x[2], math.radians(185.0))  # not -175
    assert math.isclose(x[5], math.radians(10.0) / 0.1)


def test_wheel_poses_to_track_width():
    poses = wheel_poses_from_legs([0.1, 0.1, 0.1, 0.1], [0.2, 0.2, 0.3, 0.3], [0.1, 0.0, 0.08, 0.0], 1.2)
    assert math.isclose(poses.track_m, 1.4)
    assert math.isclose(poses.body_raise_m, 0.25)
    np.testing.assert_allclose(poses.steering_rad, [0.1, 0.0, 0.08, 0.0])


def test_dead_reckoning_over_the_sample_age():
    est = StateEstimator(_flat, nominal_track_m=1.2)
    az = math.radians(90.0)  # heading east
    est.on_ins(InsSample(1.0, 0.0, 0.0, 0.0, 0.0, 2.0, az, math.radians(-10.0)))  # r = +10 deg/s
    x = est.state(1.05)
    np.testing.assert_allclose(x[:3], [0.1, 0.0, math.radians(0.5)], atol=1e-9)
    np.testing.assert_allclose(est.state(1.0)[:3], [0.0, 0.0, 0.0], atol=1e-12)
