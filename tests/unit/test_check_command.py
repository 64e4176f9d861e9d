"""``hil-gateway check``: fails clearly on a missing bus, a wrong bitrate, a DBC without a required frame,
a bad config value and an unreachable zenoh router; passes when everything is in place."""

from __future__ import annotations

import json
import re
import shutil
import socket
from pathlib import Path

import pytest

from hil_gateway.cli import main
from hil_gateway.preflight import CheckReport, check_link, run_checks
from hil_gateway.resources import data_path, dbc_dir

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config(
    tmp_path: Path,
    *,
    drive: str = "virtual:chk_drive",
    leg: str = "virtual:chk_leg",
    extra: str = "",
    zenoh: str | None = None,
    bitrate: int = 1000000,
) -> Path:
    """The shipped gateway.toml with its buses (and optionally zenoh config) replaced."""
    text = data_path("gateway.toml").read_text()
    for name, spec in (("drive", drive), ("leg", leg)):
        iface, channel = spec.split(":", 1)
        text = re.sub(
            rf"\[can\.buses\.{name}\]\n(#[^\n]*\n)?"
            r"interface = \"[^\"]*\"\nchannel = \"[^\"]*\"\nbitrate = \d+",
            f'[can.buses.{name}]\ninterface = "{iface}"\nchannel = "{channel}"\nbitrate = {bitrate}',
            text,
        )
    assert f'channel = "{drive.split(":", 1)[1]}"' in text
    if zenoh is not None:
        zpath = tmp_path / "zenoh.json5"
        zpath.write_text(zenoh)
        if "[zenoh]" in text:
            text = re.sub(r"\[zenoh\]\n(?:[^\[]*\n)", f'[zenoh]\nconfig = "{zpath}"\n', text)
        else:
            text += f'\n[zenoh]\nconfig = "{zpath}"\n'
    path = tmp_path / "gateway.toml"
    path.write_text(text + extra)
    return path


def _peer(port: int) -> str:
    return json.dumps(
        {
            "mode": "peer",
            "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
            "connect": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
    )


def _client_of(port: int) -> str:
    return json.dumps(
        {
            "mode": "client",
            "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
    )


def _levels(report: CheckReport) -> list[tuple[str, str, str]]:
    return [(f.section, f.level, f.message) for f in report.findings]


def test_everything_in_place_passes_with_a_reachable_zenoh_peer(tmp_path, capsys):
    zenoh = pytest.importorskip("zenoh")
    port = _free_port()
    listener = zenoh.open(zenoh.Config.from_json5(_peer(port)))
    try:
        cfg = _config(tmp_path, zenoh=_client_of(port))
        rc = main(["check", "--config", str(cfg), "--zenoh-timeout", "5"])
    finally:
        listener.close()
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "FAIL" not in out
    assert f"connected via tcp/127.0.0.1:{port}" in out
    assert "load 29.4 %" in out or "bus leg:" in out  # the bus-load table is printed


def test_missing_bus_fails_with_its_name(tmp_path, capsys):
    cfg = _config(tmp_path, drive="socketcan:hilgwnone0")
    rc = main(["check", "--config", str(cfg), "--skip", "zenoh"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "[ FAIL ] bus: bus drive (hilgwnone0): interface hilgwnone0 does not exist" in out


# A CAN interface as `ip -details -json link show dev can0` prints it (iproute2 ip/iplink_can.c keys)
CAN0_500K = {
    "ifindex": 4,
    "ifname": "can0",
    "flags": ["NOARP", "UP", "LOWER_UP", "ECHO"],
    "mtu": 16,
    "qdisc": "pfifo_fast",
    "operstate": "UP",
    "txqlen": 1000,
    "link_type": "can",
    "linkinfo": {
        "info_kind": "can",
        "info_data": {
            "ctrlmode": [],
            "state": "ERROR-ACTIVE",
            "berr_counter": {"tx": 0, "rx": 0},
            "restart_ms": 100,
            "bittiming": {
                "bitrate": 500000,
                "sample_point": "0.875",
                "tq": 125,
                "prop_seg": 6,
                "phase_seg1": 7,
                "phase_seg2": 2,
                "sjw": 1,
                "brp": 1,
            },
            "clock": 8000000,
        },
    },
}


def test_wrong_bitrate_fails_with_both_rates(tmp_path):
    cfg = _config(tmp_path, drive="socketcan:can0", leg="socketcan:can0")
    report, _ = run_checks(cfg, dbc_dir(), 1.0, skip={"zenoh"}, link_info=lambda name: CAN0_500K)
    fails = [m for s, lvl, m in _levels(report) if lvl == "fail"]
    assert fails == ["bus drive+leg (can0): bitrate is 500000 bit/s, the configuration says 1000000 bit/s"]


def test_link_states_are_judged():
    def judge(info):
        r = CheckReport()
        check_link("drive", "can0", 500000, info, r)
        return r.findings[-1].level, r.findings[-1].message

    assert judge(CAN0_500K)[0] == "ok"
    down = {**CAN0_500K, "flags": ["NOARP", "ECHO"]}
    assert judge(down) == (
        "fail",
        "bus drive (can0): can0 is down (ip link set can0 up type can bitrate 500000)",
    )
    busoff = json.loads(json.dumps(CAN0_500K))
    busoff["linkinfo"]["info_data"]["state"] = "BUS-OFF"
    assert judge(busoff)[0] == "fail" and "BUS-OFF" in judge(busoff)[1]
    norestart = json.loads(json.dumps(CAN0_500K))
    norestart["linkinfo"]["info_data"]["restart_ms"] = 0
    assert judge(norestart)[0] == "warn" and "restart-ms is 0" in judge(norestart)[1]
    eth = {"ifname": "can0", "flags": ["UP"], "link_type": "ether"}
    assert judge(eth) == ("fail", "bus drive (can0): can0 is not a CAN interface (link type 'ether')")
    vcan = {
        "ifname": "can0",
        "flags": ["NOARP", "UP", "LOWER_UP"],
        "link_type": "can",
        "linkinfo": {"info_kind": "vcan"},
    }
    assert judge(vcan)[0] == "ok" and "no bitrate" in judge(vcan)[1]


def test_dbc_without_a_required_frame_fails_naming_it(tmp_path, capsys):
    folder = tmp_path / "dbc"
    shutil.copytree(dbc_dir(), folder)
    drive = folder / "drive_bus.dbc"
    text = drive.read_text()
    frame_id = re.search(r"^BO_ (\d+) GNSS_COG_SOG_RAPID:", text, re.M).group(1)
    kept = []
    skipping = False
    for line in text.splitlines():
        if line.startswith(f"BO_ {frame_id} "):
            skipping = True
            continue
        if skipping and line.startswith(" SG_"):
            continue
        skipping = False
        if re.search(rf"\b{frame_id}\b", line):
            continue  # comments / attributes of the removed frame
        kept.append(line)
    drive.write_text("\n".join(kept) + "\n")
    cfg = _config(tmp_path)
    rc = main(["check", "--config", str(cfg), "--dbc-dir", str(folder), "--skip", "zenoh"])
    out = capsys.readouterr().out
    assert rc == 1
    assert f"[ FAIL ] dbc: the DBC files in {folder} lack required frame(s): GNSS_COG_SOG_RAPID" in out


@pytest.mark.parametrize(
    ("extra", "replace", "words"),
    [
        ("", ("control_period_s = 0.02", "control_period_s = -0.02"), "control_period_s"),
        ("", ('[can.drives]\nbus = "drive"', '[can.drives]\nbus = "nowhere"'), "nowhere"),
        ("\n[rt]\nsched_fifo_priority = 120\n", None, "[rt] sched_fifo_priority: must be an integer 1..99"),
        ("", ('clock = "realtime"', 'clock = "sundial"'), "[service] clock: must be one of"),
        ("", ('scenario = "test1"', 'scenario = "no_such_scenario"'), "no scenario 'no_such_scenario'"),
        ("", ("drive_s = 0.1", "drive_s = 0"), "[service.timeouts] drive_s: must be > 0"),
    ],
)
def test_bad_config_value_fails_naming_the_key(tmp_path, capsys, extra, replace, words):
    cfg = _config(tmp_path, extra=extra)
    if replace:
        text = cfg.read_text()
        assert replace[0] in text
        cfg.write_text(text.replace(replace[0], replace[1]))
    rc = main(["check", "--config", str(cfg), "--skip", "zenoh"])
    out = capsys.readouterr().out
    assert rc == 1
    assert any(line.startswith("[ FAIL ] config") and words in line for line in out.splitlines()), out


def test_not_a_toml_file_fails(tmp_path, capsys):
    bad = tmp_path / "g.toml"
    bad.write_text("[can\ncontrol_period_s = 1\n")
    assert main(["check", "--config", str(bad)]) == 1
    assert "not valid TOML" in capsys.readouterr().out
    assert main(["check", "--config", str(tmp_path / "missing.toml")]) == 1
    assert "no such file" in capsys.readouterr().out


def test_unreachable_zenoh_router_fails(tmp_path, capsys):
    pytest.importorskip("zenoh")
    port = _free_port()  # nobody listens there
    cfg = _config(tmp_path, zenoh=_client_of(port))
    rc = main(["check", "--config", str(cfg), "--zenoh-timeout", "1"])
    out = capsys.readouterr().out
    assert rc == 1
    fail = [line for line in out.splitlines() if line.startswith("[ FAIL ] zenoh")]
    assert len(fail) == 1 and (f"127.0.0.1:{port}" in fail[0] or "cannot open a zenoh session" in fail[0])


def test_the_robot_example_config_validates(tmp_path, capsys):
    """deploy/gateway.toml passes every configuration loader (buses, files and CPUs are the robot's)."""
    rc = main(["check", "--config", str(DEPLOY / "gateway.toml"), "--skip", "buses", "--skip", "zenoh"])
    out = capsys.readouterr().out
    config_fails = [line for line in out.splitlines() if line.startswith("[ FAIL ] config")]
    # the only acceptable config failure is a scenario that is not shipped yet
    assert all("scenario" in line for line in config_fails), out
    assert "[  ok  ] config: [can] valid" in out and "[  ok  ] config: [rt] valid" in out
    assert "[  ok  ] config: [service] valid" in out
    assert rc == (1 if config_fails else 0)


# ---- the command path's security on a robot configuration ---------------------------------------------
def _robot_config(tmp_path: Path, zenoh_text: str, router: Path | None = None, robot: str = "true") -> Path:
    cfg = _config(tmp_path, zenoh=zenoh_text)
    text = cfg.read_text().replace("[service]\n", f"[service]\nrobot = {robot}\n", 1)
    if router is not None:
        text = text.replace("[zenoh]\n", f'[zenoh]\nrouter_config = "{router}"\n', 1)
    cfg.write_text(text)
    return cfg


def _security(out: str) -> list[str]:
    return [line for line in out.splitlines() if "] security:" in line]


def _tls_client(port: int) -> str:
    doc = json.loads(_client_of(port))
    doc["connect"]["endpoints"] = [f"tls/127.0.0.1:{port}"]
    doc["listen"] = {"endpoints": []}
    doc["transport"] = {
        "link": {
            "protocols": ["tls"],
            "tls": {
                "root_ca_certificate": "/etc/hil-gateway/tls/ca.pem",
                "connect_certificate": "/etc/hil-gateway/tls/gateway.pem",
                "connect_private_key": "/etc/hil-gateway/tls/gateway-key.pem",
                "enable_mtls": True,
            },
        }
    }
    return json.dumps(doc)


def test_a_robot_configuration_with_the_plain_peer_config_is_refused(tmp_path, capsys):
    pytest.importorskip("zenoh")
    cfg = _robot_config(tmp_path, _peer(_free_port()))
    assert main(["check", "--config", str(cfg), "--zenoh-timeout", "1", "--skip", "busload"]) == 1
    sec = _security(capsys.readouterr().out)
    assert sec and all(line.startswith("[ FAIL ]") for line in sec)
    text = "\n".join(sec)
    assert "protocols must be" in text and "listen endpoints" in text and "no access control" in text
    assert "[service] robot = true: refused" in text


def test_off_the_robot_the_plain_config_is_only_a_warning(tmp_path, capsys):
    pytest.importorskip("zenoh")
    cfg = _robot_config(tmp_path, _peer(_free_port()), robot="false")
    main(["check", "--config", str(cfg), "--zenoh-timeout", "1", "--skip", "busload"])
    sec = _security(capsys.readouterr().out)
    assert len(sec) == 1 and sec[0].startswith("[ warn ]") and "not authenticated" in sec[0]


def test_realtime_on_real_can_interfaces_counts_as_the_robot(tmp_path):
    from hil_gateway.config import load_gateway_config
    from hil_gateway.preflight import robot_configuration

    cfg = _config(tmp_path, drive="socketcan:can0", leg="socketcan:can1")
    g = load_gateway_config(cfg)
    assert robot_configuration(g.can, g.service) == (
        True,
        "clock realtime on real CAN interfaces (drive=can0, leg=can1)",
    )
    vcan = load_gateway_config(_config(tmp_path, drive="socketcan:vcan0", leg="socketcan:vcan1"))
    assert robot_configuration(vcan.can, vcan.service)[0] is False


def test_tls_client_and_the_shipped_router_acl_pass_the_security_check(tmp_path, capsys):
    pytest.importorskip("zenoh")
    cfg = _robot_config(tmp_path, _tls_client(_free_port()), router=DEPLOY / "zenoh-router.json5")
    main(["check", "--config", str(cfg), "--zenoh-timeout", "1", "--skip", "busload"])
    sec = _security(capsys.readouterr().out)
    assert sec == [
        "[  ok  ] security: zenoh command path: TLS only, mutual TLS, access control by certificate"
    ]


def test_a_router_letting_any_tls_node_command_is_refused(tmp_path, capsys):
    pytest.importorskip("zenoh")
    router = (DEPLOY / "zenoh-router.json5").read_text()
    loose = router.replace(
        'rules: ["command_gateway"], subjects: ["operator"]',
        'rules: ["command_gateway"], subjects: ["any_tls_node"]',
    )
    assert loose != router
    rpath = tmp_path / "router.json5"
    rpath.write_text(loose)
    cfg = _robot_config(tmp_path, _tls_client(_free_port()), router=rpath)
    assert main(["check", "--config", str(cfg), "--zenoh-timeout", "1", "--skip", "busload"]) == 1
    sec = _security(capsys.readouterr().out)
    assert len(sec) == 1 and "subject 'any_tls_node' put on bitnaza/gateway/command" in sec[0]
