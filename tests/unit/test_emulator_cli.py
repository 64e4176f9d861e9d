"""plant-emulator command line: configuration errors, bus overrides, a short run on a virtual bus."""

import json

from hil_gateway.can.buses import with_interface
from hil_gateway.can.config import load_can_config
from plant_emulator.cli import main


def test_bus_override_puts_both_groups_where_asked():
    cfg = with_interface(load_can_config(), "socketcan", "vcan0", leg_channel="vcan1", prefix=None)
    assert (cfg.buses["drive"].interface, cfg.buses["drive"].channel) == ("socketcan", "vcan0")
    assert (cfg.buses["leg"].interface, cfg.buses["leg"].channel) == ("socketcan", "vcan1")
    one = with_interface(load_can_config(), "virtual", "x", prefix=None)
    assert one.buses["leg"].channel == "x"  # the leg bus shares the drive wire
    assert one.sync_buses() == ["drive"]


def test_bad_emulator_table_is_a_clear_error(tmp_path, capsys):
    cfg = tmp_path / "gw.toml"
    cfg.write_text('[can]\ncontrol_period_s = 0.02\n\n[emulator]\nclock = "sometimes"\n')
    assert main(["run", "--config", str(cfg), "--bus", "virtual", "--channel", "cli_bad"]) == 2
    err = capsys.readouterr().err
    assert "gw.toml: [emulator] clock: " in err and "sometimes" in err


def test_unknown_scenario_is_a_clear_error(capsys):
    assert main(["run", "--scenario", "test99", "--bus", "virtual", "--channel", "cli_bad2"]) == 2
    assert "test99" in capsys.readouterr().err


def test_short_realtime_run_writes_a_summary(tmp_path):
    out = tmp_path / "summary.json"
    args = ["run", "--bus", "virtual", "--channel", "cli_run", "--duration", "0.2", "--plant", "ideal"]
    args += ["--summary", str(out)]
    assert main(args) == 0
    s = json.loads(out.read_text())
    assert abs(s["t_s"] - 0.2) < 0.011
    assert s["stats"]["tx:boot_up"] == 28
    assert s["stats"]["tx:inspvacmp"] == 5 * 10  # 10 INSPVACMP of 5 fast-packet frames in 0.2 s


def test_gear_ratio_contradicting_the_robot_is_a_clear_error(tmp_path, capsys):
    cfg = tmp_path / "gw.toml"
    cfg.write_text("[can.drives]\ngear_ratio = 30.0\n")
    assert main(["run", "--config", str(cfg), "--bus", "virtual", "--channel", "cli_bad3"]) == 2
    err = capsys.readouterr().err
    assert "[can.drives] gear_ratio: 30 differs" in err and "wheel.gear_ratio = 40" in err
