"""PlantPhysics: integrates the model's plant step, legs through leg_fk, grade load, contacts, slip."""

import dataclasses
import math
import time

import numpy as np
import pytest

from hil_gateway.model.dynamics import make_plant_step, nominal_p
from hil_gateway.model.params import load_robot_params
from hil_gateway.model.stewart import LegPose, leg_geometries, leg_ik
from hil_gateway.world.scenario import GradeSection, load_scenario
from plant_emulator.physics import PlantPhysics

PARAMS = load_robot_params()


@pytest.fixture(scope="module")
def test4():
    return load_scenario("test4")


def at_path(sc, s_m, speed_mps=1.2):
    X, Y, psi = sc.path.pose_at(s_m)
    w = speed_mps / PARAMS.wheel_radius_m
    return np.array([X, Y, psi, speed_mps, 0, 0, w, w, w, w], float)


def poses_to_targets(pose: LegPose) -> np.ndarray:
    return np.array([leg_ik(pose, g) for g in leg_geometries(PARAMS)])


def test_straight_run_equals_the_models_own_integration(test4):
    rest = np.zeros(10)
    ph = PlantPhysics(PARAMS, test4, initial_state=rest)
    ph.set_motor_torque([2.0, 2.0, 2.0, 2.0])
    ph.advance(0.5)
    step = make_plant_step(PARAMS, test4.surface, 1e-3, 8)
    x = rest.copy()
    for _ in range(500):
        x = np.asarray(step(x, [2.0] * 4, nominal_p(PARAMS))).ravel()
    assert ph.t_s == pytest.approx(0.5)
    assert np.allclose(ph.state, x, rtol=1e-12, atol=1e-12)
    assert ph.state[3] > 1.0  # it accelerated
    assert ph.max_abs_slip > 0.0


def test_cylinders_move_at_the_velocity_limit_and_legs_follow_by_fk(test4):
    ph = PlantPhysics(PARAMS, test4, initial_state=np.zeros(10))
    goal = LegPose(lateral_m=0.15, height_m=0.2, yaw_rad=0.1)
    targets = poses_to_targets(goal)
    ph.set_cylinder_targets(targets)
    ph.advance(0.1)
    moved = np.abs(ph.cylinder_positions_m)
    vmax = PARAMS.leg.cylinder_speed_max_mps
    # the cylinders with the longest way to go move at exactly the limit
    assert moved.max() == pytest.approx(vmax * 0.1)
    assert np.all(moved <= vmax * 0.1 + 1e-12)
    ph.advance(2.0)
    assert np.allclose(ph.cylinder_positions_m, targets)
    for pose in ph.leg_poses:
        assert pose.lateral_m == pytest.approx(0.15, abs=1e-9)
        assert pose.height_m == pytest.approx(0.2, abs=1e-9)
        assert pose.yaw_rad == pytest.approx(0.1, abs=1e-9)
    assert ph.track_m == pytest.approx(PARAMS.track_nominal_m + 0.3)
    assert np.allclose(ph.steering_rad, 0.1)
    assert ph.body_raise_m == pytest.approx(0.2)


def test_cylinders_stop_at_the_stroke_limit(test4):
    ph = PlantPhysics(PARAMS, test4, initial_state=np.zeros(10))
    t = np.zeros((4, 6))
    t[0, :] = 5.0  # far beyond stroke_max: the leg lowers the body... until the stroke ends
    ph.set_cylinder_targets(t)
    ph.advance(6.0)
    assert np.allclose(ph.cylinder_positions_m[0], PARAMS.leg.stroke_max_m)
    assert ph.leg_poses[0].height_m > 0.5
    assert ph.leg_binds == 0


def test_a_leg_without_assembly_binds_and_the_plant_keeps_running(test4):
    ph = PlantPhysics(PARAMS, test4, initial_state=np.zeros(10))
    t = np.zeros((4, 6))
    t[0, 0] = 0.9  # one cylinder alone: no pose of the platform fits before the stroke ends
    ph.set_cylinder_targets(t)
    ph.advance(6.0)
    assert ph.leg_binds == 1
    assert 0.0 < ph.cylinder_positions_m[0, 0] < 0.9
    assert ph.t_s == pytest.approx(6.0)


def test_grade_slows_the_robot(test4):
    hill = dataclasses.replace(test4, grades=[GradeSection(0.0, 100.0, math.radians(10.0), ramp_m=0.01)])
    x0 = at_path(test4, 1.0)
    flat = PlantPhysics(PARAMS, test4, initial_state=x0)
    up = PlantPhysics(PARAMS, hill, initial_state=x0)
    for ph in (flat, up):
        ph.set_motor_torque([0.3] * 4)
        ph.advance(1.0)
    assert up.grade_rad == pytest.approx(math.radians(10.0))
    # extra deceleration m g sin(10 deg) / (m + 4 J_w / r^2) (the wheels slow down with the body)
    m_eff = PARAMS.mass_kg + 4 * PARAMS.wheel_inertia_kgm2 / PARAMS.wheel_radius_m**2
    expected = PARAMS.mass_kg * 9.81 * math.sin(math.radians(10.0)) / m_eff
    assert flat.state[3] - up.state[3] == pytest.approx(expected, rel=0.1)
    assert up.elevation_m > 0.1


def run_past(sc, s_start, pose: LegPose | None, duration_s):
    ph = PlantPhysics(PARAMS, sc, initial_state=at_path(sc, s_start))
    if pose is not None:  # start with the legs already in place
        ph.set_cylinder_targets(poses_to_targets(pose))
        ph.cylinder_positions_m = poses_to_targets(pose)
        ph._legs.forward(ph.cylinder_positions_m)
        ph._update_p()
    ph.set_motor_torque([0.25] * 4)  # about balances the drivetrain resistance at 1.2 m/s
    ph.advance(duration_s)
    return ph


def test_wide_box_hits_a_wheel_at_nominal_track_and_passes_between_widened_wheels(test4):
    hit = run_past(test4, 9.0, None, 3.5)
    assert hit.s_m > 13.5
    assert hit.collisions == 1
    assert hit.contacts[0].obstacle_id == "box1" and hit.contacts[0].part.startswith("wheel")
    clear = run_past(test4, 9.0, LegPose(lateral_m=0.2), 3.5)
    assert clear.s_m > 13.5
    assert clear.collisions == 0


def test_tall_post_hits_the_body_unless_raised(test4):
    hit = run_past(test4, 41.5, None, 3.0)
    assert hit.s_m > 45.0
    assert hit.collisions == 1 and hit.contacts[0].part == "body"
    clear = run_past(test4, 41.5, LegPose(height_m=0.8), 3.0)
    assert clear.collisions == 0


def test_a_passage_ends_when_the_robot_is_clear_and_the_next_one_counts_again(test4):
    """The contact check's broad phase (obstacles beyond the robot's reach along the path are clear)
    ends a passage as the exact check does: in contact, far away, back in contact: two collisions."""
    box = next(ob for ob in test4.obstacles if ob.id == "box1")
    ph = PlantPhysics(PARAMS, test4, initial_state=at_path(test4, 1.0))

    def teleport(s_m: float) -> None:
        ph.state = at_path(test4, s_m, 0.0)
        ph.s_m, ph.lateral_m = ph._project()
        ph._check_contacts()

    front_wheel_on_box = box.s_m + 0.5 * box.length_m - 0.5 * PARAMS.wheelbase_m
    hit, far = front_wheel_on_box, front_wheel_on_box + 8.0
    for s_m, expected in ((hit, 1), (hit + 0.05, 1), (far, 1), (hit, 2), (1.0, 2)):
        teleport(s_m)
        assert ph.collisions == expected, s_m
    assert [c.obstacle_id for c in ph.contacts] == ["box1", "box1"]


def test_bad_inputs_are_rejected(test4):
    ph = PlantPhysics(PARAMS, test4)
    with pytest.raises(ValueError, match="motor torque"):
        ph.set_motor_torque([1.0, float("nan"), 0, 0])
    with pytest.raises(ValueError, match="cylinder targets"):
        ph.set_cylinder_targets(np.zeros((4, 5)))
    with pytest.raises(ValueError, match="dt_s"):
        PlantPhysics(PARAMS, test4, dt_s=0.01)


def test_a_simulated_second_takes_well_under_a_wall_second(test4):
    ph = PlantPhysics(PARAMS, test4)
    ph.set_motor_torque([0.3] * 4)
    ph.set_cylinder_targets(poses_to_targets(LegPose(lateral_m=0.2)))  # legs moving: fk every 5 ms
    t0 = time.perf_counter()
    ph.advance(1.0)
    assert time.perf_counter() - t0 < 0.8  # generous; about 0.2 s measured
