"""[service] / [zenoh] configuration: shipped file loads, bad values are clear errors."""

from __future__ import annotations

import pytest

from hil_gateway.service.config import ServiceConfigError, load_service_config, service_config_from_dict


def test_shipped_gateway_toml_loads():
    cfg = load_service_config()
    assert cfg.clock == "realtime" and cfg.timeouts.ins_s == 0.1
    assert cfg.zenoh_config_path().name == "zenoh-peer.json5"


@pytest.mark.parametrize(
    ("service", "zenoh", "table", "key", "match"),
    [
        ({"clock": "sundial"}, None, "service", "clock", "must be one of 'realtime', 'lockstep'"),
        ({"bogus": 1}, None, "service", "bogus", "unknown key"),
        ({"timeouts": {"ins_s": -1}}, None, "service.timeouts", "ins_s", "must be > 0"),
        ({"timeouts": {"gps_s": 1}}, None, "service.timeouts", "gps_s", "unknown key"),
        ({"perception": {"hold_s": 0}}, None, "service.perception", None, "hold_s must be > 0"),
        ({"supervisor": "x"}, None, "service", "supervisor", "expected a table"),
        ({"brake_gain_nm_per_radps": "a lot"}, None, "service", "brake_gain_nm_per_radps", "number"),
        ({}, {"config": 5}, "zenoh", "config", "must be a string"),
        ({}, {"router": "x"}, "zenoh", "router", "unknown key"),
    ],
)
def test_bad_values_name_the_key(service, zenoh, table, key, match):
    with pytest.raises(ServiceConfigError, match=match) as err:
        service_config_from_dict(service, zenoh, "gateway.toml")
    assert (err.value.file, err.value.table, err.value.key) == ("gateway.toml", table, key)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ServiceConfigError, match="not found"):
        load_service_config(tmp_path / "none.toml")
    p = tmp_path / "g.toml"
    p.write_text("[service\n")
    with pytest.raises(ServiceConfigError, match="not valid TOML"):
        load_service_config(p)
    p.write_text('[zenoh]\nconfig = "z.json5"\n')
    assert load_service_config(p).zenoh_config_path(tmp_path) == tmp_path / "z.json5"
