"""Event trigger Gamma (eq 9) and behaviours (eqs 10-11): the decision table and the plans it makes."""

from __future__ import annotations

import numpy as np
import pytest

from hil_gateway.control.behaviours import (
    BehaviourPlanner,
    Progress,
    RobotGeometry,
    TriggerConfig,
    decide,
    gamma_of,
    required_track_m,
)
from hil_gateway.control.types import LegState
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.obstacles import ObstacleEvent

PARAMS = load_robot_params()
GEOM = RobotGeometry.from_params(PARAMS)
CFG = TriggerConfig()


def ob(width: float, height: float, lateral: float = 0.0, s: float = 20.0, oid: str = "o") -> ObstacleEvent:
    return ObstacleEvent(oid, 0.0, s, lateral, width, height, 0.5, "box")


def test_paper_obstacles_get_the_paper_behaviours():
    # Test 4: 1.6 m wide x 0.4 m high -> widen (Gamma = 1); 0.5 m wide x 1.45 m high -> raise (Gamma = 0)
    assert decide(ob(1.6, 0.4), GEOM, CFG) == "widen"
    assert gamma_of(ob(1.6, 0.4), GEOM, CFG) == 1
    assert decide(ob(0.5, 1.45), GEOM, CFG) == "raise"
    assert gamma_of(ob(0.5, 1.45), GEOM, CFG) == 0
    # route: 1.5 m wide at B -> widen, 1.3 m high at C -> raise, 1.65 m pedestrian at D -> too tall
    assert decide(ob(1.5, 0.4), GEOM, CFG) == "widen"
    assert decide(ob(0.5, 1.3), GEOM, CFG) == "raise"
    assert decide(ob(0.5, 1.65), GEOM, CFG) == "stop"


@pytest.mark.parametrize(
    "width,height,expected",
    [
        (0.3, 0.2, "pass"),  # fits between the wheels, under the body
        (0.3, 0.9, "raise"),  # fits between the wheels, higher than the nominal clearance 0.70 m
        (0.3, 1.50, "raise"),  # 1.50 + 0.05 margin = max clearance 1.55
        (0.3, 1.51, "stop"),  # above the max clearance
        (1.3, 0.2, "widen"),  # 1.3 + 0.08 + 0.1 = 1.48 > d0 = 1.40
        (1.66, 0.2, "widen"),  # 1.84 <= d0 + Delta d_max = 1.85
        (1.68, 0.2, "stop"),  # 1.86 > 1.85: too wide to straddle
        (1.6, 1.0, "widen"),  # widen and raise together
        (1.6, 1.6, "stop"),  # wide enough but too tall
        (3.0, 0.1, "stop"),
    ],
)
def test_decision_table(width, height, expected):
    assert decide(ob(width, height), GEOM, CFG) == expected
    assert gamma_of(ob(width, height), GEOM, CFG) == (1 if expected == "widen" else 0)


def test_gamma_boundaries_follow_eq9_interval():
    d0, dmax = GEOM.track_nominal_m, GEOM.track_nominal_m + GEOM.track_stretch_max_m
    extra = GEOM.wheel_width_m + 2 * GEOM.lateral_clearance_m
    # required track exactly d0 -> no widening; just above -> widen; exactly the max -> still widen
    assert gamma_of(ob(d0 - extra, 0.2), GEOM, CFG) == 0
    assert gamma_of(ob(d0 - extra + 1e-3, 0.2), GEOM, CFG) == 1
    assert gamma_of(ob(dmax - extra, 0.2), GEOM, CFG) == 1
    assert gamma_of(ob(dmax - extra + 1e-3, 0.2), GEOM, CFG) == 0


def test_off_centre_obstacle_needs_a_wider_track_and_far_one_is_clear():
    centred = required_track_m(ob(0.6, 0.2), GEOM)
    shifted = required_track_m(ob(0.6, 0.2, lateral=0.5), GEOM)
    assert shifted == pytest.approx(centred + 1.0)
    # entirely outside the wheels' outer flanks: nothing to do even if tall
    assert decide(ob(0.5, 2.0, lateral=1.5), GEOM, CFG) == "clear"


def _law(speed: float = 1.0):
    return lambda s_m: s_m / speed  # reference at constant speed from s = 0 at t = 0


def test_widen_plan_is_complete_before_the_obstacle_and_restores_after():
    planner = BehaviourPlanner(GEOM, CFG)
    o = ob(1.6, 0.4, s=20.0, oid="box1")
    assert planner.update([o], 0.0, _law()) is True
    plan = planner.plans["box1"]
    reach = GEOM.front_reach_m
    t_front_at_obstacle = 20.0 - reach  # reference front reaches the near edge
    t_rear_clear = 20.0 + 0.5 + reach  # rear passes the far edge
    assert plan.t_up1 <= t_front_at_obstacle - CFG.along_margin_m + 1e-9
    assert plan.t_dn0 >= t_rear_clear
    assert planner.track_at(plan.t_up0 - 0.1) == pytest.approx(GEOM.track_nominal_m)
    # while any wheel is next to the obstacle, the track is the required one
    for t in np.linspace(t_front_at_obstacle, t_rear_clear, 7):
        assert planner.track_at(t) == pytest.approx(required_track_m(o, GEOM))
    assert planner.track_at(plan.t_dn1 + 0.1) == pytest.approx(GEOM.track_nominal_m)
    # Gamma = 1 only during the two track ramps; behaviour names in order
    assert planner.gamma_at(plan.t_up0 - 0.01) == 0
    assert planner.gamma_at(0.5 * (plan.t_up0 + plan.t_up1)) == 1
    assert planner.gamma_at(0.5 * (plan.t_up1 + plan.t_dn0)) == 0
    assert planner.gamma_at(0.5 * (plan.t_dn0 + plan.t_dn1)) == 1
    names = [planner.behaviour_at(t) for t in (0.0, 0.5 * (plan.t_up0 + plan.t_up1), 20.0, plan.t_dn0 + 0.01)]
    assert names == ["track", "widen", "wide", "restore"]
    assert planner.switch_times() == [plan.t_up0, plan.t_up1, plan.t_dn0, plan.t_dn1]
    # no change on a repeated identical event
    assert planner.update([o], 1.0, _law()) is False


def test_raise_plan_raises_the_body_over_the_obstacle_without_gamma():
    planner = BehaviourPlanner(GEOM, CFG)
    planner.update([ob(0.5, 1.45, s=30.0, oid="post")], 0.0, _law())
    p = planner.plans["post"]
    need = 1.45 + CFG.height_margin_m - GEOM.clearance_nominal_m
    assert planner.raise_at(30.0) == pytest.approx(need)
    assert planner.track_at(30.0) == pytest.approx(GEOM.track_nominal_m)
    assert all(planner.gamma_at(t) == 0 for t in np.linspace(0, p.t_dn1 + 1, 50))


def test_uncrossable_obstacle_makes_a_stop_before_it():
    planner = BehaviourPlanner(GEOM, CFG)
    planner.update([ob(0.5, 1.65, s=30.0, oid="ped")], 0.0, _law())
    assert planner.plans["ped"].decision == "stop"
    s_stop = planner.stop_s_m()
    assert s_stop is not None and s_stop + GEOM.front_reach_m <= 30.0 - CFG.stop_gap_m + 1e-9
    assert planner.behaviour_at(5.0) == "stop"
    assert planner.switch_times() == []


def test_obstacle_seen_too_late_ramps_at_once_and_the_gate_holds_before_its_zone():
    # before: a late widen became a stop for the rest of the run; now the legs widen at once and the
    # reference holds the robot before the zone until they report the pose (then it crosses)
    planner = BehaviourPlanner(GEOM, CFG)
    o = ob(1.6, 0.4, s=20.0, oid="late")
    # ready-by point is 20 - reach - margin = 18.75 m; the ramp needs 0.38 / 0.15 = 2.5 s; at 1 m/s the
    # robot at 17 m would be there at 18.75 s
    here = Progress(s_m=17.0, v_mps=1.0)
    planner.update([o], 17.0, _law(), here)
    p = planner.plans["late"]
    assert p.decision == "widen" and p.late and p.up_started and p.t_up0 == 17.0
    enter = 20.0 - GEOM.front_reach_m - CFG.zone_margin_m
    reqs = planner.stop_requests(17.0, here, None, brake_m=0.1, time_of_s=_law())
    assert [(r.kind, r.source) for r in reqs] == [("gate", "late")] and reqs[0].s_m == pytest.approx(enter)
    assert planner.behaviour_at(17.0) == "hold"
    # held before the zone; once the legs report the target pose the hold is lifted
    waiting = Progress(s_m=enter - 0.05, v_mps=0.0)
    assert planner.stop_requests(18.0, waiting, LegState(1.45, 0.0), 0.0, _law())  # still narrow
    assert planner.stop_requests(19.6, waiting, LegState(p.d_target_m, 0.0), 0.0, _law()) == []
    # seen in time: widen, not late, no hold while the legs follow the plan
    planner2 = BehaviourPlanner(GEOM, CFG)
    planner2.update([o], 16.0, _law())
    assert planner2.plans["late"].decision == "widen" and not planner2.plans["late"].late
