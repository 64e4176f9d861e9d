"""Stewart leg kinematics: IK -> FK round trip, stroke and joint limits, required workspace."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hil_gateway.model.params import load_robot_params
from hil_gateway.model.stewart import (
    LegFkSolver,
    LegKinematicsError,
    LegPose,
    LegsIkSolver,
    is_reachable,
    leg_fk,
    leg_geometries,
    leg_ik,
    reach_violations,
    within_stroke,
    workspace_ranges,
)

P = load_robot_params()
LEGS = leg_geometries(P)
REQUIRED = {
    "lateral_m": (0.0, P.track_stretch_max_m / 2),
    "height_m": (0.0, P.raise_max_m),
    "yaw_rad": (-P.leg.steer_max_rad, P.leg.steer_max_rad),
}


def _pose_error(a: LegPose, b: LegPose) -> float:
    return max(abs(getattr(a, f) - getattr(b, f)) for f in a.__dataclass_fields__)


def test_nominal_pose_is_zero_elongation_and_reachable():
    for g in LEGS:
        assert np.allclose(leg_ik(LegPose(), g), 0.0, atol=1e-15)
        assert reach_violations(LegPose(), g) == []


@pytest.mark.parametrize("leg", range(4))
def test_ik_then_fk_returns_the_pose(leg):
    g = LEGS[leg]
    rng = np.random.default_rng(leg)
    poses = [
        LegPose(lateral_m=lat, height_m=h, yaw_rad=yaw)
        for lat, h, yaw in itertools.product(
            (0.0, 0.1, P.track_stretch_max_m / 2), (0.0, 0.4, P.raise_max_m), (-0.6, 0.0, 0.3, 0.6)
        )
    ]
    poses += [
        LegPose(*rng.uniform([-0.05, 0, -0.6, -0.05, -0.1, -0.1], [0.25, 0.85, 0.6, 0.05, 0.1, 0.1]))
        for _ in range(20)
    ]
    for pose in poses:
        back = leg_fk(leg_ik(pose, g), g)
        assert _pose_error(back, pose) <= 1e-9, pose
        assert np.max(np.abs(leg_ik(back, g) - leg_ik(pose, g))) <= 1e-12


def test_fk_tracks_from_a_guess():
    g = LEGS[0]
    pose = LegPose(lateral_m=0.2, height_m=0.8, yaw_rad=0.5)
    back = leg_fk(leg_ik(pose, g), g, guess=LegPose(lateral_m=0.19, height_m=0.79, yaw_rad=0.49))
    assert _pose_error(back, pose) <= 1e-9


@pytest.mark.parametrize("leg", range(4))
def test_compiled_fk_agrees_with_the_reference(leg):
    """LegFkSolver (the Newton step as a CasADi function) gives leg_fk's poses and leg_fk's errors."""
    g = LEGS[leg]
    fk = LegFkSolver(g)
    rng = np.random.default_rng(10 + leg)
    guess = None
    for _ in range(30):
        pose = LegPose(*rng.uniform([-0.05, 0, -0.6, -0.05, -0.1, -0.1], [0.25, 0.85, 0.6, 0.05, 0.1, 0.1]))
        e = leg_ik(pose, g)
        fast, ref = fk.solve(e, guess=guess), leg_fk(e, g, guess=guess)
        assert _pose_error(fast, ref) <= 1e-12
        assert _pose_error(fast, pose) <= 1e-9
        guess = fast
    with pytest.raises(LegKinematicsError, match="6 finite"):
        fk.solve(np.array([0.0, 0.0, math.nan, 0.0, 0.0, 0.0]))
    with pytest.raises(LegKinematicsError, match="non-positive"):
        fk.solve(np.full(6, -5.0))
    with pytest.raises(LegKinematicsError, match="no convergence"):
        fk.solve(np.full(6, 0.9), max_iter=3)  # far outside the workspace: Newton cannot get there


def test_compiled_ik_of_all_legs_agrees_with_the_reference():
    """LegsIkSolver (the four legs in one CasADi call) gives leg_ik's elongations; a non-finite pose gives
    a NaN row for its leg only."""
    ik = LegsIkSolver(LEGS)
    rng = np.random.default_rng(7)
    lo, hi = [-0.05, 0, -0.6, -0.05, -0.1, -0.1], [0.25, 0.85, 0.6, 0.05, 0.1, 0.1]
    for _ in range(30):
        poses = [LegPose(*rng.uniform(lo, hi)) for _ in LEGS]
        ref = np.array([leg_ik(p, g) for p, g in zip(poses, LEGS, strict=True)])
        np.testing.assert_allclose(ik.elongations(poses), ref, rtol=0, atol=1e-13)
    poses[2] = LegPose(yaw_rad=math.nan)
    out = ik.elongations(poses)
    assert np.all(np.isnan(out[2])) and np.all(np.isfinite(np.delete(out, 2, axis=0)))


def test_lateral_is_outwards_for_both_sides():
    """Outward motion of a left leg is +y of the body, of a right leg -y: same elongations, mirrored."""
    pose = LegPose(lateral_m=0.2, height_m=0.3)
    left, right = leg_ik(pose, LEGS[0]), leg_ik(pose, LEGS[2])
    assert sorted(left) == pytest.approx(sorted(right), abs=1e-12)
    assert not np.allclose(left, right)  # different cylinders lengthen on the two sides


def test_raising_the_body_lengthens_all_cylinders_equally():
    e = leg_ik(LegPose(height_m=0.5), LEGS[1])
    assert np.allclose(e, e[0]) and 0.45 < e[0] < 0.5


@pytest.mark.parametrize("leg", range(4))
def test_required_workspace_is_reachable(leg):
    """Track widening (Delta d_max / 2 per side) + body raise + steering range, in every combination."""
    g = LEGS[leg]
    for lat, h, yaw in itertools.product(*(np.linspace(lo, hi, 5) for lo, hi in REQUIRED.values())):
        pose = LegPose(lateral_m=lat, height_m=h, yaw_rad=yaw)
        assert reach_violations(pose, g) == [], pose


def test_stroke_limits_reject_unreachable_poses():
    g = LEGS[0]
    too_high = LegPose(height_m=P.raise_max_m + 0.3)
    assert not is_reachable(too_high, g)
    assert any("beyond stroke" in v for v in reach_violations(too_high, g))
    assert not within_stroke(leg_ik(too_high, g), g)
    too_low = LegPose(height_m=-0.2)  # body below its nominal clearance
    assert any("below stroke" in v for v in reach_violations(too_low, g))
    too_wide = LegPose(lateral_m=1.0)
    assert any("joint tilt" in v for v in reach_violations(too_wide, g))


def test_workspace_ranges_cover_the_requirement_and_are_tight():
    g = LEGS[2]
    ranges = workspace_ranges(g)
    for field, (lo, hi) in REQUIRED.items():
        assert ranges[field][0] <= lo and ranges[field][1] >= hi
    hmax = ranges["height_m"][1]
    assert is_reachable(LegPose(height_m=hmax - 1e-6), g)
    assert not is_reachable(LegPose(height_m=hmax + 1e-6), g)
    # at full widening and raise the steering range still covers the requirement
    corner = workspace_ranges(
        g, LegPose(lateral_m=REQUIRED["lateral_m"][1], height_m=REQUIRED["height_m"][1])
    )
    assert corner["yaw_rad"][0] <= -P.leg.steer_max_rad and corner["yaw_rad"][1] >= P.leg.steer_max_rad


def test_bad_fk_input_is_a_clear_error():
    g = LEGS[0]
    with pytest.raises(LegKinematicsError, match="6 finite"):
        leg_fk(np.array([0.0, 0.0, math.nan, 0.0, 0.0, 0.0]), g)
    with pytest.raises(LegKinematicsError, match="6 finite"):
        leg_fk(np.zeros(5), g)
    with pytest.raises(LegKinematicsError, match="non-positive"):
        leg_fk(np.full(6, -5.0), g)
    with pytest.raises(LegKinematicsError, match="non-finite"):
        leg_ik(LegPose(yaw_rad=math.inf), g)
