"""deploy/: systemd-analyze accepts the unit; the example gateway.toml lists every option; can.env agrees."""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from hil_gateway.can.config import BusConfig, CanConfig, load_can_config
from hil_gateway.rt import RtConfig, rt_config_from_dict

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
UNIT_PREFIX = "/opt/hil-gateway/venv"  # venv location of the README section "Deploying on the robot"


def _systemd_analyze() -> str | None:
    """systemd-analyze, installing Debian's `systemd` package when it is missing and we may (root + apt)."""
    found = shutil.which("systemd-analyze")
    if found or os.geteuid() != 0 or shutil.which("apt-get") is None:
        return found
    subprocess.run(
        ["apt-get", "install", "-y", "--no-install-recommends", "systemd"],
        capture_output=True,
        timeout=600,
        env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"},
    )
    return shutil.which("systemd-analyze")


def test_systemd_analyze_verify_accepts_the_unit(tmp_path):
    analyze = _systemd_analyze()
    if analyze is None:
        pytest.skip("systemd-analyze is not installed and could not be installed (Debian package: systemd)")
    # the unit names the robot's install prefix; verify checks that every Exec*= binary exists, so the
    # test points the prefix at this checkout's virtual environment (the only change made to the file)
    venv = Path(sys.executable).parent.parent
    if not (venv / "bin" / "hil-gateway").exists():
        pytest.skip(f"no hil-gateway entry point in {venv}/bin (install the project into the venv)")
    text = (DEPLOY / "hil-gateway.service").read_text()
    assert UNIT_PREFIX in text
    unit = tmp_path / "hil-gateway.service"
    unit.write_text(text.replace(UNIT_PREFIX, str(venv)))
    proc = subprocess.run(
        [analyze, "verify", "--man=no", str(unit)], capture_output=True, text=True, timeout=120
    )
    # verify exits 0 even for unknown keys; it then prints a warning: require silence too
    problems = [ln for ln in proc.stderr.splitlines() if "hil-gateway.service" in ln]
    assert proc.returncode == 0 and problems == [], proc.stderr


def test_unit_brings_can_up_restarts_on_failure_and_allows_real_time():
    text = (DEPLOY / "hil-gateway.service").read_text()
    service = text.split("[Service]", 1)[1].split("[Install]", 1)[0]
    pre = [ln for ln in service.splitlines() if ln.startswith("ExecStartPre=")]
    for iface, rate in (("CAN_DRIVE_IF", "CAN_DRIVE_BITRATE"), ("CAN_LEG_IF", "CAN_LEG_BITRATE")):
        assert any(
            f"ip link set ${{{iface}}} type can bitrate ${{{rate}}} restart-ms ${{CAN_RESTART_MS}}" in ln
            for ln in pre
        )
        assert any(f"ip link set ${{{iface}}} txqueuelen ${{CAN_TXQUEUELEN}} up" in ln for ln in pre)
    assert any("hil-gateway check --config /etc/hil-gateway/gateway.toml" in ln for ln in pre)
    assert "\nRestart=on-failure\n" in service
    assert "\nLimitRTPRIO=" in service and "\nLimitMEMLOCK=infinity\n" in service
    assert "\nEnvironmentFile=/etc/hil-gateway/can.env\n" in service


def _env(path: Path) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            key, value = line.split("=", 1)
            out[key] = value
    return out


def test_can_env_matches_the_example_gateway_toml():
    env = _env(DEPLOY / "can.env")
    cfg = load_can_config(DEPLOY / "gateway.toml")
    assert env["CAN_DRIVE_IF"] == cfg.buses[cfg.drives.bus].channel
    assert int(env["CAN_DRIVE_BITRATE"]) == cfg.buses[cfg.drives.bus].bitrate
    assert env["CAN_LEG_IF"] == cfg.buses[cfg.cylinders.bus].channel
    assert int(env["CAN_LEG_BITRATE"]) == cfg.buses[cfg.cylinders.bus].bitrate
    assert int(env["CAN_RESTART_MS"]) > 0 and int(env["CAN_TXQUEUELEN"]) >= 100


def _keys(table: dict, prefix: str = "") -> set[str]:
    out = set()
    for key, value in table.items():
        name = f"{prefix}{key}"
        out.add(name)
        if isinstance(value, dict):
            out |= _keys(value, name + ".")
    return out


def test_example_gateway_toml_lists_and_documents_every_option():
    from hil_gateway.service.config import ROS2_KEYS, ServiceConfig, load_service_config

    path = DEPLOY / "gateway.toml"
    doc = tomllib.loads(path.read_text())
    keys = _keys(doc)
    # every option of every loader appears in the example
    want = {f"can.{f.name}" for f in dataclasses.fields(CanConfig) if f.name != "buses"}
    for section in ("drives", "cylinders", "ins", "gateway"):
        cls = type(getattr(CanConfig(), section))
        want |= {f"can.{section}.{f.name}" for f in dataclasses.fields(cls)}
    for bus in ("drive", "leg"):
        want |= {f"can.buses.{bus}.{f.name}" for f in dataclasses.fields(BusConfig) if f.name != "kwargs"}
    nested = {"timeouts", "supervisor", "perception", "can_monitor", "commissioning"}
    for f in dataclasses.fields(ServiceConfig):
        if f.name in nested:
            cls = type(getattr(ServiceConfig(), f.name))
            want |= {f"service.{f.name}.{g.name}" for g in dataclasses.fields(cls)}
        elif f.name not in ("zenoh_config", "zenoh_router_config", "ros2"):
            want.add(f"service.{f.name}")
    want |= {"zenoh.config", "zenoh.router_config"} | {f"zenoh.{k}" for k in ROS2_KEYS}
    want |= {f"rt.{f.name}" for f in dataclasses.fields(RtConfig)}
    assert sorted(want - keys) == []
    # and each option line carries a comment (on the line or just above it)
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        m = re.match(r"^([A-Za-z_0-9]+)\s*=", line)
        if m and not line.lstrip().startswith("#"):
            documented = "#" in line or lines[i - 1].lstrip().startswith("#")
            assert documented, f"deploy/gateway.toml line {i + 1}: {m.group(1)} has no comment"
    # the loaders accept it
    load_can_config(path)
    load_service_config(path)
    assert rt_config_from_dict(doc["rt"]).sched_fifo_priority == 80
