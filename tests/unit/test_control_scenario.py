"""Scenarios: shipped files load, paths have the documented geometry, eq 2 holds, perception, bad files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil_gateway.world.path import Path, Segment
from hil_gateway.world.scenario import (
    ScenarioError,
    curvature_from_reference,
    load_scenario,
    scenario_from_dict,
    shipped_scenarios,
)
from hil_gateway.world.speed import SpeedConfig, TimeLaw


def test_every_shipped_scenario_loads_and_matches_table2():
    names = shipped_scenarios()
    assert {"test1", "test2", "test3", "test4"} <= set(names)
    for n in names:
        sc = load_scenario(n)
        assert sc.name == n and sc.path.length_m > 10.0
    assert [load_scenario(n).controller for n in ("test1", "test2", "test3", "test4")] == [
        "no1",
        "no2",
        "no1",
        "no1",
    ]
    t4 = load_scenario("test4")
    dims = sorted((o.width_m, o.height_m) for o in t4.obstacles)
    assert dims == [(0.5, 1.45), (1.6, 0.4)]
    assert load_scenario("test3").obstacles == []
    # Line 1 == Line 1, Line 2 == Line 2
    np.testing.assert_allclose(load_scenario("test1").path.y, load_scenario("test2").path.y)
    np.testing.assert_allclose(load_scenario("test3").path.y, load_scenario("test4").path.y)


def test_lane_change_geometry_and_curvature():
    p = Path([Segment("straight", length_m=5.0), Segment("lane_change", length_m=20.0, offset_m=3.0)])
    X, Y, psi = p.pose_at(p.length_m)
    assert X == pytest.approx(25.0, abs=1e-6) and Y == pytest.approx(3.0, abs=1e-6)
    assert psi == pytest.approx(0.0, abs=1e-4)  # heading back along X after the change
    assert p.curvature_at(0.0) == 0.0 and abs(p.curvature_at(p.length_m - 1e-3)) < 1e-3
    # heading is the integral of curvature: compare with the geometric tangent
    tang = np.arctan2(np.gradient(p.y), np.gradient(p.x))  # on the 1 cm samples
    np.testing.assert_allclose(p.psi[1:-1], tang[1:-1], atol=1e-3)


def test_arc_segment_turns_by_its_angle():
    p = Path([Segment("arc", radius_m=10.0, angle_deg=90.0)])
    X, Y, psi = p.pose_at(p.length_m)
    assert (X, Y) == pytest.approx((10.0, 10.0), abs=1e-3)
    assert psi == pytest.approx(math.pi / 2, abs=1e-3)
    assert p.curvature_at(5.0) == pytest.approx(0.1)
    s, lat = p.project(0.0 + 10.0 * math.sin(0.5) * 0.9, 10.0 * (1 - math.cos(0.5)) * 0.9 + 0.0)
    assert lat > 0.0  # inside of a left turn is to the left


def test_eq2_curvature_of_the_reference_equals_the_path_curvature():
    sc = load_scenario("test1")
    t = np.arange(0.0, 20.0, 0.01)
    xr = np.array([sc.reference(tk).x_ref for tk in t])
    K = curvature_from_reference(t, xr[:, 0], xr[:, 1])
    kappa = np.array([sc.reference(tk).curvature_1pm for tk in t])
    inner = slice(10, -10)
    np.testing.assert_allclose(K[inner], np.abs(kappa[inner]), atol=2e-3)
    # direction C_d = sign of the curvature (left turn first, then right)
    d = np.array([sc.reference(tk).direction for tk in t])
    assert set(d) == {-1, 0, 1}


def test_time_law_reaches_cruise_and_stops_at_the_stop_point():
    law = TimeLaw(SpeedConfig(cruise_mps=1.5, initial_mps=0.5, accel_mps2=0.5), 40.0, s_stop_m=20.0)
    assert law.v_at(0.0) == pytest.approx(0.5)
    assert law.v_at(5.0) == pytest.approx(1.5, abs=1e-6)
    assert law.s_at(39.0) == pytest.approx(20.0, abs=1e-3) and law.v_at(39.0) == 0.0
    assert np.all(np.diff(law.s) >= 0.0)


def test_visible_obstacles_respects_detection_range():
    sc = load_scenario("test4")  # box1 at s = 12 m, detection 10 m
    X, Y, psi = sc.path.pose_at(1.0)
    assert sc.visible_obstacles(X, Y, psi, 0.5) == []
    X, Y, psi = sc.path.pose_at(3.0)
    seen = sc.visible_obstacles(X, Y, psi, 2.5)
    assert [o.id for o in seen] == ["box1"] and seen[0].stamp_s == 2.5 and seen[0].width_m == 1.6
    X, Y, psi = sc.path.pose_at(12.3)  # under the robot: still reported
    assert [o.id for o in sc.visible_obstacles(X, Y, psi, 9.0)] == ["box1"]
    X, Y, psi = sc.path.pose_at(15.0)  # behind
    assert sc.visible_obstacles(X, Y, psi, 12.0) == []


def test_initial_state_starts_on_the_reference_at_speed():
    sc = load_scenario("test1", wheel_radius_m=0.1)
    x0 = sc.initial_state
    np.testing.assert_allclose(x0[:3], sc.reference(0.0).x_ref)
    assert x0[3] == pytest.approx(1.5) and np.allclose(x0[6:], 15.0)


BASE = {"name": "x", "duration_s": 5.0, "path": [{"type": "straight", "length_m": 10.0}]}


@pytest.mark.parametrize(
    "change,match",
    [
        ({"colour": "red"}, "unknown key"),
        ({"path": []}, "at least one"),
        ({"path": [{"type": "spiral", "length_m": 3}]}, "unknown segment type"),
        ({"path": [{"type": "straight", "length_m": -1}]}, "length_m > 0"),
        ({"controller": "no9"}, "controller"),
        ({"duration_s": 0}, "duration_s"),
        ({"speed": {"cruise_mps": 5.0}}, "cruise_mps"),
        ({"obstacles": [{"s_m": 4, "width_m": -1, "height_m": 1}]}, "width_m"),
        ({"obstacles": [{"s_m": 40, "width_m": 1, "height_m": 1}]}, "outside the path"),
        ({"grades": [{"s_start_m": 1, "s_end_m": 5, "grade_deg": 30}]}, "27 deg"),
        ({"speed": {"stop_at_end": "yes"}}, "stop_at_end"),
        ({"path": [{"type": "straight", "length_m": 5, "free_width_left_m": -1}]}, "free widths"),
        ({"path": [{"type": "straight", "length_m": 5, "free_left": 2}]}, "unknown key"),
    ],
)
def test_bad_scenarios_give_clear_errors(change, match):
    doc = {**BASE, **change}
    with pytest.raises(ScenarioError, match=match):
        scenario_from_dict(doc)


def test_missing_scenario_names_the_shipped_ones():
    with pytest.raises(ScenarioError, match="test1"):
        load_scenario("no_such_scenario")


def test_free_width_beside_the_path_per_segment():
    doc = {
        **BASE,
        "path": [
            {"type": "straight", "length_m": 10.0, "free_width_left_m": 3.0},
            {"type": "straight", "length_m": 10.0, "free_width_left_m": 2.0, "free_width_right_m": 1.0},
        ],
    }
    path = scenario_from_dict(doc).path
    assert path.free_width(1.0, 5.0) == (3.0, None)  # the right side is not known on segment 1
    assert path.free_width(12.0, 15.0) == (2.0, 1.0)
    assert path.free_width(5.0, 15.0) == (2.0, None)  # the smallest over both segments
    assert scenario_from_dict(BASE).path.free_width(0.0, 10.0) == (None, None)  # default: unknown


def test_windowed_projection_does_not_jump_to_a_far_part_of_the_path():
    # a hairpin: the return leg passes 1 m from the outgoing one
    doc = {
        **BASE,
        "path": [
            {"type": "straight", "length_m": 10.0},
            {"type": "arc", "radius_m": 0.5, "angle_deg": 180.0},
            {"type": "straight", "length_m": 10.0},
        ],
    }
    path = scenario_from_dict(doc).path
    s_global, _ = path.project(5.0, 0.6)  # nearer the return leg (y = 1 m)
    s_near, lat = path.project(5.0, 0.6, s_hint_m=5.0, window_m=3.0)
    assert s_global > 10.0 and s_near == pytest.approx(5.0, abs=0.01) and lat == pytest.approx(0.6)
