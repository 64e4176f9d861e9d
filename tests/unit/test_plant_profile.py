"""Plant profiles: the shipped files, clear errors for bad ones, overrides, what they do to the parameters."""

from __future__ import annotations

import math

import pytest

from hil_gateway.can.config import load_can_config
from hil_gateway.model.params import load_robot_params
from hil_gateway.world.geodesy import EnuOrigin
from plant_emulator.config import EmulatorConfig
from plant_emulator.devices import plant_models
from plant_emulator.profile import (
    DEFAULT_PLANT_PROFILE,
    PlantProfile,
    PlantProfileError,
    load_plant_profile,
    shipped_profiles,
)

PARAMS = load_robot_params()
ORIGIN = EnuOrigin(39.97, 116.316, 50.0)


def test_both_shipped_profiles_load_and_the_default_is_one_of_them():
    assert {"ideal", "bitnaza"} <= set(shipped_profiles())
    assert DEFAULT_PLANT_PROFILE in shipped_profiles()
    assert load_plant_profile(None).name == DEFAULT_PLANT_PROFILE
    ideal = load_plant_profile("ideal")
    # ideal is every default: the plant before profiles existed
    bare = PlantProfile(name="ideal")
    for part in ("params", "tire", "drive", "cylinder", "ins", "sim"):
        assert getattr(ideal, part) == getattr(bare, part), part
    assert ideal.plant_params(PARAMS) is PARAMS


def test_bitnaza_differs_from_the_nominal_model_within_its_tolerances():
    b = load_plant_profile("bitnaza")
    plant = b.plant_params(PARAMS)
    for got, nominal, tol in (
        (plant.mass_kg, PARAMS.mass_kg, 0.10),
        (plant.yaw_inertia_kgm2, PARAMS.yaw_inertia_kgm2, 0.30),
        (plant.wheel_inertia_kgm2, PARAMS.wheel_inertia_kgm2, 0.20),
        (plant.surfaces["dry_asphalt"].c1, PARAMS.surfaces["dry_asphalt"].c1, 0.15),
        (plant.surfaces["dry_asphalt"].c2, PARAMS.surfaces["dry_asphalt"].c2, 0.25),
    ):
        assert got != nominal and abs(got / nominal - 1.0) <= tol
    assert plant.wheel_inertia_kgm2 == pytest.approx(PARAMS.wheel_inertia_kgm2 * b.params.wheel_inertia_scale)
    assert 0.0 < plant.gear_efficiency <= 1.0
    assert plant.leg.cylinder_speed_max_mps < PARAMS.leg.cylinder_speed_max_mps
    # the SPAN-CPT figures (RTK, RMS) and the 20 ms latency
    e = b.ins
    assert (e.position_rms_m, e.velocity_rms_mps, e.latency_s) == (0.01, 0.02, 0.02)
    assert math.degrees(e.roll_pitch_rms_rad) == pytest.approx(0.015)
    assert math.degrees(e.heading_rms_rad) == pytest.approx(0.05)
    assert e.position_correlation_s > 0 and e.heading_correlation_s > 0  # time-correlated, not white
    assert b.drive.torque_time_constant_s > 0 and b.drive.torque_ripple_fraction > 0
    assert b.drive.encoder_counts_per_rev > 0 and b.cylinder.time_constant_s > 0
    assert b.sim.io == "emulated"


@pytest.mark.parametrize(
    "text, words",
    [
        ("[ins]\nposition_rms_m = -0.01\n", ["[ins]", "position_rms_m", ">= 0"]),
        ("[params]\nmass_scale = 0\n", ["[params]", "mass_scale", "> 0"]),
        ("[params]\nmas_scale = 1.1\n", ["[params]", "unknown key", "mas_scale"]),
        ("[drive]\ntorque_ripple_per_rev = 1.5\n", ["[drive]", "torque_ripple_per_rev", "integer"]),
        ("[drive]\ntorque_ripple_fraction = 1.0\n", ["[drive]", "torque_ripple_fraction"]),
        ('[sim]\nio = "magic"\n', ["[sim]", "io", "magic"]),
        ("[tyre]\nc1_scale = 1.0\n", ["unknown table", "tyre"]),
        ('[ins]\nlatency_s = "20 ms"\n', ["[ins]", "latency_s", "number"]),
        ("[ins\nlatency_s = 0.02\n", ["not valid TOML"]),
    ],
)
def test_a_bad_profile_file_is_an_error_naming_file_table_and_key(tmp_path, text, words):
    path = tmp_path / "robot_x.toml"
    path.write_text(text)
    with pytest.raises(PlantProfileError) as err:
        load_plant_profile(path)
    msg = str(err.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, (w, msg)


def test_unknown_profile_name_lists_the_shipped_ones():
    with pytest.raises(PlantProfileError, match="bitnaza"):
        load_plant_profile("bitnaza2")


def test_a_partial_file_takes_ideal_values_for_the_rest(tmp_path):
    path = tmp_path / "heavy.toml"
    path.write_text("[params]\nmass_scale = 1.2\n")
    p = load_plant_profile(str(path))
    assert p.name == "heavy" and p.params.mass_scale == 1.2 and p.ins == load_plant_profile("ideal").ins
    assert p.plant_params(PARAMS).mass_kg == pytest.approx(1.2 * PARAMS.mass_kg)


def test_overrides_for_campaigns():
    b = load_plant_profile("bitnaza")
    o = b.with_overrides({"params.mass_scale": 1.1, "ins.heading_rms_deg": 0.1, "sim.io": "direct"})
    assert o.params.mass_scale == 1.1 and math.degrees(o.ins.heading_rms_rad) == pytest.approx(0.1)
    assert o.sim.io == "direct" and o.name == "bitnaza" and "overrides" in o.source
    assert o.ins.position_rms_m == b.ins.position_rms_m  # the rest unchanged
    assert b.params.mass_scale == 1.05  # the original is untouched (frozen)
    ideal = load_plant_profile("ideal").with_overrides({"drive.torque_time_constant_s": 0.01})
    assert ideal.drive.torque_time_constant_s == 0.01
    for bad, word in (
        ({"params.mass": 1.0}, "unknown key"),
        ({"nope.mass_scale": 1.0}, "unknown table"),
        ({"mass_scale": 1.0}, "table.key"),
        ({"params.mass_scale": -1.0}, "mass_scale"),
    ):
        with pytest.raises(PlantProfileError, match=word):
            b.with_overrides(bad)


def test_plant_models_apply_the_profile_and_the_precedence_of_the_encoder():
    can_cfg = load_can_config()
    ideal = plant_models(PARAMS, load_plant_profile("ideal"), 0, can_cfg, ORIGIN)
    assert ideal.drive.encoder_counts_per_rev == can_cfg.drives.encoder_increments_per_rev
    assert ideal.drive.torque_time_constant_s == 0.0 and ideal.ins.errors.latency_s == 0.0
    assert ideal.ins.errors.position_rms_m == 0.0 and ideal.params is PARAMS
    b = load_plant_profile("bitnaza")
    m = plant_models(PARAMS, b, 3, can_cfg, ORIGIN)
    assert m.drive.encoder_counts_per_rev == b.drive.encoder_counts_per_rev
    assert m.drive.torque_time_constant_s == b.drive.torque_time_constant_s
    assert m.ins.errors == b.ins and m.ins.errors.latency_s == 0.02 and m.ins.seed == 3
    assert m.physics_options.cylinder_time_constant_s == b.cylinder.time_constant_s
    explicit = plant_models(PARAMS, b, 0, can_cfg, ORIGIN, EmulatorConfig(encoder_increments_per_rev=4096))
    assert explicit.drive.encoder_counts_per_rev == 4096  # an explicit [emulator] setting wins
    # the drives' ripple phases come from the seed: reproducible, and another seed gives others
    assert m.ripple_phases_rad == plant_models(PARAMS, b, 3, can_cfg, ORIGIN).ripple_phases_rad
    assert m.ripple_phases_rad != plant_models(PARAMS, b, 4, can_cfg, ORIGIN).ripple_phases_rad
    s = m.summary()
    assert s["profile"] == "bitnaza" and s["seed"] == 3
    assert (s["ins_position_noise_m"], s["ins_velocity_noise_mps"], s["ins_latency_s"]) == (0.01, 0.02, 0.02)
    assert s["ins_heading_noise_deg"] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="seed"):
        plant_models(PARAMS, b, -1, can_cfg, ORIGIN)


def test_non_zero_emulator_ins_figures_replace_the_profiles():
    b = load_plant_profile("bitnaza")
    cfg = EmulatorConfig(ins_position_noise_m=0.5, ins_attitude_noise_rad=math.radians(0.2))
    m = plant_models(PARAMS, b, 0, load_can_config(), ORIGIN, cfg)
    e = m.ins.errors
    assert e.position_rms_m == 0.5 and e.velocity_rms_mps == b.ins.velocity_rms_mps  # zero: the profile's
    assert e.roll_pitch_rms_rad == e.heading_rms_rad == math.radians(0.2)
    assert e.latency_s == b.ins.latency_s and e.position_correlation_s == b.ins.position_correlation_s
    summary = m.summary()
    assert summary["ins_position_noise_m"] == 0.5
    assert summary["ins_heading_noise_deg"] == pytest.approx(0.2)
