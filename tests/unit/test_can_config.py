"""CAN configuration: the shipped default loads; bad values give a clear ConfigError naming the key."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import pytest

from hil_gateway.can.config import (
    CanConfig,
    ConfigError,
    config_from_dict,
    default_config_path,
    load_can_config,
)


def _raw() -> dict:
    with default_config_path().open("rb") as fh:
        return tomllib.load(fh)["can"]


def test_shipped_default_matches_dataclass_defaults() -> None:
    cfg = load_can_config()
    assert cfg == CanConfig()
    assert cfg.control_period_s == 0.02
    assert cfg.drives.nodes == (1, 2, 3, 4)
    assert cfg.cylinders.nodes[1] == (0x21, 0x22, 0x23, 0x24, 0x25, 0x26)
    assert cfg.ins.inspvacmp_pgn == 130816 and cfg.ins.source_address == 0x80
    assert cfg.sync_buses() == ["drive", "leg"]


def _set(raw: dict, dotted: str, value) -> dict:
    raw = copy.deepcopy(raw)
    *path, last = dotted.split(".")
    d = raw
    for p in path:
        d = d.setdefault(p, {})
    d[last] = value
    return raw


@pytest.mark.parametrize(
    ("key", "value", "table", "bad_key", "needle"),
    [
        ("drives.nodes", [1, 2, 3], "can.drives", "nodes", "expected 4 node ids"),
        ("drives.nodes", [1, 2, 3, 128], "can.drives", "nodes[3]", "integer 1..127, got 128"),
        ("drives.nodes", [1, 2, 3, 3], "can", None, "node id 3"),
        ("drives.nodes", [1, 2, 3, "4"], "can.drives", "nodes[3]", "must be an integer"),
        ("drives.rated_torque_nm", 0, "can.drives", "rated_torque_nm", "must be > 0"),
        ("drives.rated_torque_nm", -5.0, "can.drives", "rated_torque_nm", "must be > 0"),
        ("drives.gear_ratio", "40", "can.drives", "gear_ratio", "must be a finite number"),
        ("drives.velocity_unit", "rad/s", "can.drives", "velocity_unit", "must be one of"),
        ("drives.bus", "can7", "can.drives", "bus", "unknown bus 'can7'"),
        ("drives.max_speed", 3, "can.drives", "max_speed", "unknown key"),
        ("cylinders.nodes", [[0x11] * 6] * 3, "can.cylinders", "nodes", "expected 4 lists"),
        ("cylinders.increments_per_m", 0, "can.cylinders", "increments_per_m", "must be > 0"),
        ("ins.source_address", 254, "can.ins", "source_address", "0..253"),
        ("ins.inspvacmp_pgn", 59904, "can.ins", "inspvacmp_pgn", "PDU1"),
        ("ins.inspvacmp_pgn", 129025, "can.ins", "inspvacmp_pgn", "collides"),
        ("ins.inspvacmp_priority", 8, "can.ins", "inspvacmp_priority", "0..7"),
        ("gateway.status_id", 0x800, "can.gateway", "status_id", "1..2047"),
        ("gateway.status_id", 0x181, "can", None, "COB-ID 0x181"),
        ("control_period_s", 0, "can", "control_period_s", "must be > 0"),
        ("buses.drive.bitrate", 0, "can.buses.drive", "bitrate", "10000..8000000"),
        ("buses.drive.channel", "", "can.buses.drive", "channel", "channel name or number"),
        ("buses.drive.channel", ["can0"], "can.buses.drive", "channel", "channel name or number"),
        ("buses.drive.fd", "yes", "can.buses.drive", "fd", "true or false"),
        ("ins.inspvacmp_rate_hz", math.inf, "can.ins", "inspvacmp_rate_hz", "finite"),
        ("control_period_s", math.nan, "can", "control_period_s", "finite"),
        ("drives.heartbeat_period_s", math.inf, "can.drives", "heartbeat_period_s", "finite"),
        ("colour", "red", "can", "colour", "unknown key"),
    ],
)
def test_bad_values_are_rejected_with_the_key(key: str, value, table: str, bad_key, needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        config_from_dict(_set(_raw(), key, value))
    assert (err.value.table, err.value.key) == (table, bad_key)
    assert needle in str(err.value)


def test_file_table_and_key_in_the_message(tmp_path: Path) -> None:
    path = tmp_path / "gateway.toml"
    path.write_text(default_config_path().read_text().replace("bitrate = 1000000", "bitrate = 0", 1))
    with pytest.raises(ConfigError) as err:
        load_can_config(path)
    assert str(err.value).startswith(f"{path}: [can.buses.drive] bitrate: must be an integer 10000..8000000")


def test_cylinder_node_clashing_with_drive_on_a_shared_bus() -> None:
    raw = _set(_raw(), "cylinders.bus", "drive")
    raw["cylinders"]["nodes"][0][0] = 2  # drive W2 is node 2 on the same bus
    with pytest.raises(ConfigError, match="node id 2"):
        config_from_dict(raw)


def test_everything_on_one_bus_is_valid() -> None:
    raw = _set(_raw(), "cylinders.bus", "drive")
    del raw["buses"]["leg"]
    cfg = config_from_dict(raw)
    assert cfg.sync_buses() == ["drive"]


def test_two_names_for_one_wire_share_sync() -> None:
    raw = _set(_raw(), "buses.leg.channel", "can0")
    cfg = config_from_dict(raw)
    assert cfg.sync_buses() == ["drive"]
    assert cfg.aliases("leg") == ["drive", "leg"]


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_can_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_can_config(tmp_path)  # a folder
    bad = tmp_path / "bad.toml"
    bad.write_text("[can\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_can_config(bad)
    nocan = tmp_path / "nocan.toml"
    nocan.write_text("[service]\nx = 1\n")
    with pytest.raises(ConfigError, match=r"no \[can\] table"):
        load_can_config(nocan)
    partial = tmp_path / "partial.toml"
    partial.write_text("[can]\ncontrol_period_s = 0.01\n[can.drives]\nnodes = [5, 6, 7, 8]\n")
    cfg = load_can_config(partial)
    assert cfg.control_period_s == 0.01 and cfg.drives.nodes == (5, 6, 7, 8)
    assert cfg.cylinders == CanConfig().cylinders
