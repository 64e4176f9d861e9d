"""Every TOML loader: one bad value gives a ConfigError naming the right file, table and key; gateway.toml is
read once into a GatewayConfig; the shipped and deploy files load."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

from hil_gateway.can.config import CanConfig, load_can_config
from hil_gateway.cli import main
from hil_gateway.config import GatewayConfig, load_gateway_config
from hil_gateway.errors import ConfigError, HilError
from hil_gateway.model.params import load_robot_params
from hil_gateway.preflight import CheckReport, check_config
from hil_gateway.resources import data_path
from hil_gateway.rt import RtConfig
from hil_gateway.service.config import ServiceConfig, load_service_config
from hil_gateway.tomlconf import Table, read_toml
from hil_gateway.world.scenario import load_scenario
from plant_emulator.config import EmulatorConfig, load_emulator_config

DEPLOY_TOML = Path(__file__).resolve().parents[2] / "deploy" / "gateway.toml"


def _edited(tmp_path: Path, shipped: Path, old: str, new: str, name: str | None = None) -> Path:
    text = shipped.read_text()
    assert old in text
    path = tmp_path / (name or shipped.name)
    path.write_text(text.replace(old, new, 1))
    return path


def _gateway_toml(tmp_path: Path, old: str, new: str) -> Path:
    return _edited(tmp_path, data_path("gateway.toml"), old, new)


G, R = "gateway.toml", "robot.toml"
RT_BAD = "[rt]\nsched_fifo_priority = 0\n[zenoh]\n"
EMU_BAD = "[emulator]\ndt_s = 0.01\n[zenoh]\n"


@pytest.mark.parametrize(
    ("load", "shipped", "old", "new", "table", "key"),
    [
        (load_robot_params, R, "slip_cap = ", "slip_cap = 2.0 #", "tire", "slip_cap"),
        (load_robot_params, R, "c2 = ", "c2 = -1.0 #", "tire.surfaces.dry_asphalt", "c2"),
        (load_can_config, G, "bitrate = 1000000", "bitrate = 0", "can.buses.drive", "bitrate"),
        (load_can_config, G, "status_id = 0x120", "status_id = true", "can.gateway", "status_id"),
        (load_service_config, G, "ins_s = 0.1", "ins_s = -0.1", "service.timeouts", "ins_s"),
        (load_service_config, G, 'clock = "realtime"', 'clock = "sundial"', "service", "clock"),
        (load_service_config, G, "hold_s = 1.0", "hold_s = 1.0\nhold = 2", "service.perception", "hold"),
        (load_gateway_config, G, "[zenoh]\n", RT_BAD, "rt", "sched_fifo_priority"),
        (load_gateway_config, G, 'config = ""', "config = 7", "zenoh", "config"),
        (load_emulator_config, G, "[zenoh]\n", EMU_BAD, "emulator", "dt_s"),
        (
            load_scenario,
            "scenarios/test4.toml",
            "height_m = 0.4",
            "height_m = -0.4",
            "obstacles #1",
            "height_m",
        ),
        (
            load_scenario,
            "scenarios/test1.toml",
            "cruise_mps = 1.5",
            "cruise_mps = 'x'",
            "speed",
            "cruise_mps",
        ),
        (load_scenario, "scenarios/route.toml", "duration_s = 155.0", "duration_s = 0", None, "duration_s"),
    ],
)
def test_one_bad_value_names_file_table_and_key(tmp_path, load, shipped, old, new, table, key):
    path = _edited(tmp_path, data_path(*shipped.split("/")), old, new)
    with pytest.raises(ConfigError) as err:
        load(path)
    e = err.value
    assert (e.file, e.table, e.key) == (str(path), table, key)
    where = f"[{table}] {key}: " if table else f"{key}: "
    assert str(e) == f"{path}: {where}{e.message}"


def test_scenario_table_of_an_unknown_top_level_key(tmp_path):
    path = _edited(tmp_path, data_path("scenarios", "test1.toml"), "duration_s", "colour = 'red'\nduration_s")
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    assert (err.value.file, err.value.table, err.value.key) == (str(path), None, "colour")
    assert "unknown key" in err.value.message


def test_missing_file_and_bad_toml_name_the_file(tmp_path):
    missing = tmp_path / "none.toml"
    bad = tmp_path / "bad.toml"
    bad.write_text("[can\n")
    for load in (
        load_robot_params,
        load_can_config,
        load_service_config,
        load_gateway_config,
        load_emulator_config,
    ):
        with pytest.raises(ConfigError, match="cannot read: file not found") as err:
            load(missing)
        assert err.value.file == str(missing) and err.value.table is None
        with pytest.raises(ConfigError, match="not valid TOML") as err:
            load(bad)
        assert err.value.file == str(bad)
    with pytest.raises(ConfigError, match="not valid TOML") as err:
        load_scenario(bad)
    assert err.value.file == str(bad)


def test_check_reports_each_bad_part_with_file_table_and_key(tmp_path):
    path = _gateway_toml(tmp_path, "status_period_s = 0.1", "status_period_s = 0")
    path.write_text(path.read_text().replace("control_period_s = 0.02", "control_period_s = 'fast'"))
    report = CheckReport()
    loaded = check_config(path, report)
    fails = [f.message for f in report.failures()]
    assert fails == [
        f"{path}: [can] control_period_s: must be a finite number > 0, got 'fast'",
        f"{path}: [service] status_period_s: must be > 0, got 0",
    ]
    assert loaded.can is None and loaded.service is None and loaded.rt == RtConfig()


def test_run_names_file_table_and_key(tmp_path, capsys):
    path = _gateway_toml(tmp_path, "brake_torque_max_nm = 1.5", "brake_torque_max_nm = -1.5")
    assert main(["run", "--config", str(path), "--no-zenoh", "--duration-s", "0.1"]) == 2
    err = capsys.readouterr().err
    assert f"hil-gateway run: {path}: [service] brake_torque_max_nm: must be >= 0, got -1.5" in err


def test_gateway_config_reads_every_part_once():
    cfg = load_gateway_config()
    assert isinstance(cfg, GatewayConfig)
    assert cfg.can == load_can_config() == CanConfig()
    assert cfg.service == load_service_config() == ServiceConfig()
    assert cfg.rt == RtConfig()
    assert cfg.path == data_path("gateway.toml") and cfg.scenario == "test1"
    assert cfg.zenoh_config_path() == data_path("zenoh-peer.json5")


def test_deploy_gateway_toml_loads_as_one_config():
    cfg = load_gateway_config(DEPLOY_TOML)
    assert cfg.can == load_can_config(DEPLOY_TOML)
    assert cfg.service == load_service_config(DEPLOY_TOML)
    assert cfg.rt.sched_fifo_priority == 80
    assert cfg.zenoh_config_path() == Path("/etc/hil-gateway/zenoh-gateway.json5")


def test_relative_zenoh_config_is_relative_to_the_file(tmp_path):
    path = _gateway_toml(tmp_path, 'config = ""', 'config = "z.json5"')
    assert load_gateway_config(path).zenoh_config_path() == tmp_path / "z.json5"


def test_emulator_defaults_without_table_or_file(tmp_path):
    assert load_emulator_config(None) == EmulatorConfig()
    assert load_emulator_config(data_path("gateway.toml")) == EmulatorConfig()


def test_table_reader_defaults_bounds_and_unknown_keys():
    t = Table({"a": 2, "b": True, "s": "x", "sub": {"k": 1}, "arr": [{"v": 1}, 5]}, "top", file="f.toml")
    assert t.number("a", gt=0) == 2.0 and isinstance(t.number("a"), float)
    assert t.number("missing", 1.5) == 1.5 and t.integer("a", ge=1, le=3) == 2
    assert t.flag("b") is True and t.text("s") == "x" and t.choice("s", ("x", "y")) == "x"
    assert t.table("sub").name == "top.sub" and t.table("nothing").raw == {}
    for call, key, words in [
        (lambda: t.number("a", lt=2), "a", "must be < 2, got 2"),
        (lambda: t.number("b"), "b", "must be a finite number, got True"),
        (lambda: t.integer("a", ge=3, le=5), "a", "must be an integer 3..5, got 2"),
        (lambda: t.number("nope"), "nope", "required key is missing"),
        (lambda: t.table("s"), "s", "expected a table, got 'x'"),
        (lambda: t.check_keys({"a", "b", "s", "sub"}), "arr", "unknown key (allowed: a, b, s, sub)"),
        (lambda: t.check_keys({"a"}), None, "unknown keys arr, b, s, sub (allowed: a)"),
    ]:
        with pytest.raises(ConfigError) as err:
            call()
        assert (err.value.file, err.value.table, err.value.key) == ("f.toml", "top", key)
        assert err.value.message == words
    with pytest.raises(ConfigError) as err:
        t.tables("arr")
    assert (err.value.table, err.value.key) == ("top.arr #2", None)


def test_config_error_is_a_value_error_and_survives_pickling():
    e = ConfigError("must be > 0, got 0", file="g.toml", table="can", key="control_period_s")
    assert isinstance(e, HilError) and isinstance(e, ValueError)
    assert str(e) == "g.toml: [can] control_period_s: must be > 0, got 0"
    back = pickle.loads(pickle.dumps(e))
    assert (str(back), back.file, back.table, back.key) == (str(e), "g.toml", "can", "control_period_s")
    assert read_toml(data_path("gateway.toml"))["service"]["scenario"] == "test1"
