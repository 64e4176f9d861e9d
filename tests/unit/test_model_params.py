"""Robot parameters: Table 1 values, the obstacle/clearance design rules, climb, bad files."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from hil_gateway.model.params import RobotParamsError, load_robot_params
from hil_gateway.resources import data_path


@pytest.fixture(scope="module")
def params():
    return load_robot_params()


def test_table_1_values(params):
    assert (params.length_m, params.width_m, params.height_m) == (1.5, 1.5, 1.2)
    assert params.mass_kg == 278.0
    assert params.wheel_radius_m * 2 == pytest.approx(0.2)
    assert params.gear_ratio == 40.0
    assert params.max_climb_rad == pytest.approx(math.radians(27.0))
    assert params.max_speed_mps == pytest.approx(10.0 / 3.6)
    assert params.k_motor == pytest.approx(params.gear_ratio * params.gear_efficiency)
    # reflected rotor inertia dominates J_w
    assert params.motor_rotor_inertia_kgm2 * params.gear_ratio**2 > params.hub_inertia_kgm2
    assert 0.1 <= params.wheel_inertia_kgm2 <= 0.2


def test_robot_fits_its_outer_dimensions(params):
    assert params.wheelbase_m + 2 * params.wheel_radius_m <= params.length_m + 1e-12
    assert params.track_nominal_m + params.wheel_width_m <= params.width_m + 1e-12


def test_obstacle_1_6_m_wide_is_straddled_by_widening(params):
    d0, dmax = params.track_nominal_m, params.track_stretch_max_m
    for width in (1.6, 1.5):  # Test 4's first obstacle, the route's marker B
        assert d0 < width < d0 + dmax  # eq 9: Gamma = 1
        assert params.required_track_m(width) <= params.track_max_m
        assert params.inner_gap_m(params.required_track_m(width)) > width
    # a 0.4 m high obstacle passes under the body at nominal clearance
    assert params.clearance_nominal_m > 0.4


def test_narrow_tall_obstacle_passes_under_the_raised_body(params):
    width, height = 0.5, 1.45
    assert not params.track_nominal_m < width < params.track_max_m  # eq 9: Gamma = 0
    assert params.inner_gap_m(params.track_nominal_m) >= width + 2 * params.lateral_clearance_m
    assert params.clearance_nominal_m < height < params.clearance_max_m
    assert 1.3 < params.clearance_max_m  # the route's marker C obstacle
    assert params.clearance_max_m < 1.65  # a 1.65 m pedestrian is too tall to pass under


def test_motor_torque_bound_climbs_27_deg(params):
    fx_per_wheel = params.mass_kg * params.gravity_mps2 * math.sin(params.max_climb_rad) / 4
    wheel_torque = fx_per_wheel * params.wheel_radius_m + params.coulomb_nm
    assert wheel_torque / params.k_motor < params.motor_torque_max_nm
    # dry asphalt friction holds the robot on the slope
    assert params.surface("dry_asphalt").mu(params.surface("dry_asphalt").peak_slip) > math.tan(
        params.max_climb_rad
    )


def test_max_speed_needs_less_than_the_torque_bound(params):
    w = params.max_speed_mps / params.wheel_radius_m
    t_s = params.viscous_nms * w + params.coulomb_nm
    assert t_s / params.k_motor < params.motor_torque_max_nm


def test_unknown_surface_is_a_clear_error(params):
    with pytest.raises(RobotParamsError, match="unknown surface 'lava'"):
        params.surface("lava")


def _edited(tmp_path: Path, old: str, new: str) -> Path:
    text = data_path("robot.toml").read_text()
    assert old in text
    p = tmp_path / "robot.toml"
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize(
    ("old", "new", "table", "key", "message"),
    [
        ("mass_kg = 278.0", "mass_kg = -1.0", "body", "mass_kg", "must be > 0, got -1.0"),
        ("mass_kg = 278.0", "mass_kg = 'heavy'", "body", "mass_kg", "must be a finite number"),
        ("mass_kg = 278.0", "", "body", "mass_kg", "required key is missing"),
        ("mass_kg = 278.0", "mass_kg = 278.0\nmass_lb = 600", "body", "mass_lb", "unknown key"),
        ("gear_efficiency = 0.90", "gear_efficiency = 1.5", "wheel", "gear_efficiency", "in (0, 1]"),
        ("stroke_min_m = -0.06", "stroke_min_m = 0.1", "leg", "stroke_min_m", "must be < 0"),
        ("[leg]", "[legs]", None, "legs", "unknown table"),
        ("[leg]", "[wheel.extra]\nx = 1\n[leg]", "wheel", "extra", "unknown key"),
        ("c1 = 1.2801", "c1 = nan", "tire.surfaces.dry_asphalt", "c1", "finite"),
    ],
)
def test_bad_parameter_files_name_the_key(tmp_path, old, new, table, key, message):
    path = _edited(tmp_path, old, new)
    with pytest.raises(RobotParamsError, match=re.escape(message)) as err:
        load_robot_params(path)
    assert (err.value.file, err.value.table, err.value.key) == (str(path), table, key)


def test_unreadable_and_invalid_toml(tmp_path):
    with pytest.raises(RobotParamsError, match="cannot read: file not found"):
        load_robot_params(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[body\nmass_kg = 1")
    with pytest.raises(RobotParamsError, match="not valid TOML"):
        load_robot_params(bad)
