"""Pre-flight checks of ``hil-gateway check --config gateway.toml``: is this machine ready for the service?

Checks, in order, each with a clear message:

1. configuration: the TOML parses; ``[can]``, ``[service]``/``[zenoh]`` and ``[rt]`` pass their loaders'
   validation; the scenario exists; CPUs named by ``[rt] cpu_affinity`` exist (warning);
2. DBC files: each parses (cantools, strict) and together they define every frame the codec needs;
3. buses: every configured socketcan interface exists, is a CAN interface, is up, runs at the configured
   bitrate (from ``ip -details -json link show``), is not bus-off; restart-ms 0 is a warning;
4. zenoh: the configured zenoh file loads and a session opens (and reaches its router when the file names
   connect endpoints) within ``--zenoh-timeout-s``; on a robot configuration (``robot_configuration``) the
   command path must be authenticated and access-controlled (``perception.zenoh_policy``): TLS-only
   mutual-TLS client, router (``[zenoh] router_config``) with access control by certificate name;
5. the bus-load estimate per bus (warning above 50 %).

Each finding is "ok", "warn" or "fail" (:class:`CheckReport`); the command fails when any check failed.
Layering: above ``hil_gateway.config`` (which imports the service's config), below the commands.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil_gateway.can.config import CanConfig
from hil_gateway.config import GATEWAY_TABLES, gateway_config_parts
from hil_gateway.errors import ConfigError
from hil_gateway.perception.zenoh_policy import command_path_problems, view_of
from hil_gateway.rt import RtConfig
from hil_gateway.service.config import ServiceConfig
from hil_gateway.tomlconf import read_toml
from hil_gateway.world.scenario import ScenarioError, load_scenario

BUSLOAD_LIMIT = 0.5  # per bus, docs/architecture.md


@dataclass(frozen=True)
class Finding:
    """One check result: ``level`` is "ok", "warn" or "fail"."""

    section: str
    level: str
    message: str

    def line(self) -> str:
        tag = {"ok": "  ok  ", "warn": " warn ", "fail": " FAIL "}[self.level]
        return f"[{tag}] {self.section}: {self.message}"


@dataclass
class CheckReport:
    """All findings, in order; ``failed`` is True when any is a failure."""

    findings: list[Finding] = field(default_factory=list)

    def add(self, section: str, level: str, message: str) -> None:
        self.findings.append(Finding(section, level, message))

    @property
    def failed(self) -> bool:
        return any(f.level == "fail" for f in self.findings)

    def failures(self) -> list[Finding]:
        return [f for f in self.findings if f.level == "fail"]


# ------------------------------------------------------------------------------------------- configuration
@dataclass
class LoadedConfig:
    """What the configuration check could load (None where loading failed)."""

    path: Path
    can: CanConfig | None = None
    service: ServiceConfig | None = None
    rt: RtConfig | None = None


def check_config(path: Path, report: CheckReport) -> LoadedConfig:
    """Parse the file once and validate every part on its own; each failure names the file and the key."""
    loaded = LoadedConfig(path=path)
    if not path.is_file():
        report.add("config", "fail", f"{path}: no such file")
        return loaded
    try:
        doc = read_toml(path)
    except ConfigError as exc:
        report.add("config", "fail", str(exc))
        return loaded
    for table in sorted(set(doc) - set(GATEWAY_TABLES)):
        report.add("config", "warn", f"{path}: unknown table [{table}] is ignored")
    for name, part in gateway_config_parts(doc, path).items():
        if isinstance(part, ConfigError):
            report.add("config", "fail", str(part))
        else:
            setattr(loaded, name, part)
            report.add("config", "ok", f"[{name}] valid ({_SUMMARY[name](part)})")
    if loaded.rt is not None and loaded.rt.cpu_affinity is not None and hasattr(os, "sched_getaffinity"):
        missing = sorted(set(loaded.rt.cpu_affinity) - set(range(os.cpu_count() or 1)))
        if missing:
            level = "fail" if loaded.rt.required else "warn"
            report.add(
                "config",
                level,
                f"[rt] cpu_affinity names CPU(s) {missing}, this machine has {os.cpu_count()}",
            )
    if loaded.service is not None:
        _check_scenario(loaded.service.scenario, path.parent, report)
    return loaded


def _can_summary(can: CanConfig) -> str:
    buses = ", ".join(f"{n}={b.interface}:{b.channel}@{b.bitrate}" for n, b in can.buses.items())
    return f"control period {can.control_period_s * 1e3:g} ms; {buses}"


def _service_summary(service: ServiceConfig) -> str:
    return f"scenario {service.scenario!r}, clock {service.clock}"


def _rt_summary(rt: RtConfig) -> str:
    parts = []
    if rt.sched_fifo_priority is not None:
        parts.append(f"SCHED_FIFO {rt.sched_fifo_priority}")
    if rt.cpu_affinity is not None:
        parts.append(f"CPUs {list(rt.cpu_affinity)}")
    if rt.lock_memory:
        parts.append("mlockall")
    if rt.freeze_gc:
        parts.append("gc.freeze")
    return ", ".join(parts) or "no real-time knobs"


_SUMMARY: dict[str, Callable[[Any], str]] = {
    "can": _can_summary,
    "service": _service_summary,
    "rt": _rt_summary,
}


def _check_scenario(name: str, base_dir: Path, report: CheckReport) -> None:
    candidate = base_dir / name
    target = str(candidate) if name.endswith(".toml") and candidate.is_file() else name
    try:
        sc = load_scenario(target)
        report.add(
            "config", "ok", f"scenario {sc.name!r} loads ({sc.duration_s:g} s, controller {sc.controller})"
        )
    except ScenarioError as exc:
        report.add("config", "fail", f"[service] scenario: {exc}")


# ------------------------------------------------------------------------------------------------ DBC files
def check_dbc(can_cfg: Any, dbc_folder: Path, report: CheckReport) -> None:
    """Each DBC file parses and the set defines every frame the codec needs (codec.TEMPLATES)."""
    import cantools

    from hil_gateway.can.codec import TEMPLATES, Codec

    files = sorted(dbc_folder.glob("*.dbc"))
    if not files:
        report.add("dbc", "fail", f"no DBC files in {dbc_folder}")
        return
    names: dict[str, str] = {}
    for f in files:
        try:
            db = cantools.database.load_file(str(f), strict=True)
        except Exception as exc:  # cantools raises several unrelated types on bad files
            report.add("dbc", "fail", f"{f.name}: cannot be parsed: {type(exc).__name__}: {exc}")
            continue
        for m in db.messages:
            names.setdefault(m.name, f.name)
        report.add("dbc", "ok", f"{f.name}: {len(db.messages)} frames")
    missing = [t for t in TEMPLATES if t not in names]
    if missing:
        report.add(
            "dbc", "fail", f"the DBC files in {dbc_folder} lack required frame(s): {', '.join(missing)}"
        )
        return
    if can_cfg is None:
        return
    try:
        Codec(can_cfg, dbc_folder)
        report.add("dbc", "ok", f"all {len(TEMPLATES)} required frames present; codec layout checks pass")
    except (ValueError, KeyError) as exc:
        report.add("dbc", "fail", f"codec refuses the DBC files in {dbc_folder}: {exc}")


# ----------------------------------------------------------------------------------------------------- buses
LinkInfo = Callable[[str], dict[str, Any] | None]


def ip_link_info(ifname: str) -> dict[str, Any] | None:
    """``ip -details -json link show dev IF`` as a dict; None when the interface does not exist.

    Raises RuntimeError when iproute2 is missing or its output cannot be read.
    """
    ip = shutil.which("ip") or "/usr/sbin/ip"
    if not os.path.exists(ip):
        raise RuntimeError("iproute2 ('ip') is not installed")
    proc = subprocess.run(
        [ip, "-details", "-json", "link", "show", "dev", ifname], capture_output=True, text=True, timeout=10
    )
    if proc.returncode != 0:
        if "does not exist" in proc.stderr or "Cannot find device" in proc.stderr:
            return None
        raise RuntimeError(f"ip link show {ifname}: {proc.stderr.strip()}")
    try:
        items = json.loads(proc.stdout)
    except json.JSONDecodeError as exc:
        raise RuntimeError(f"ip link show {ifname}: unreadable JSON: {exc}") from exc
    return items[0] if items else None


def check_link(
    name: str, ifname: str, bitrate: int, info: dict[str, Any] | None, report: CheckReport
) -> None:
    """Judge one socketcan interface from its ``ip -details -json`` record."""
    where = f"bus {name} ({ifname})"
    if info is None:
        report.add("bus", "fail", f"{where}: interface {ifname} does not exist")
        return
    kind = (info.get("linkinfo") or {}).get("info_kind")
    if info.get("link_type") != "can":
        report.add(
            "bus", "fail", f"{where}: {ifname} is not a CAN interface (link type {info.get('link_type')!r})"
        )
        return
    flags = info.get("flags") or []
    if "UP" not in flags:
        report.add(
            "bus", "fail", f"{where}: {ifname} is down (ip link set {ifname} up type can bitrate {bitrate})"
        )
        return
    if kind == "vcan":
        report.add("bus", "ok", f"{where}: vcan interface up (virtual: no bitrate to check)")
        return
    data = (info.get("linkinfo") or {}).get("info_data") or {}
    actual = (data.get("bittiming") or {}).get("bitrate")
    if actual is None:
        report.add("bus", "fail", f"{where}: {ifname} reports no bit timing; expected {bitrate} bit/s")
        return
    if int(actual) != int(bitrate):
        report.add(
            "bus", "fail", f"{where}: bitrate is {actual} bit/s, the configuration says {bitrate} bit/s"
        )
        return
    state = data.get("state", "")
    if state == "BUS-OFF" or state == "STOPPED":
        report.add("bus", "fail", f"{where}: controller state {state}")
        return
    msg = f"{where}: up at {actual} bit/s, state {state or 'unknown'}, txqueuelen {info.get('txqlen')}"
    if data.get("restart_ms", 0) == 0:
        report.add("bus", "warn", msg + "; restart-ms is 0: a bus-off stays off (set restart-ms)")
    elif state == "ERROR-PASSIVE":
        report.add("bus", "warn", msg + " (error passive: check wiring and termination)")
    else:
        report.add("bus", "ok", msg + f", restart-ms {data.get('restart_ms')}")


def check_buses(can_cfg: Any, report: CheckReport, link_info: LinkInfo = ip_link_info) -> None:
    """Every distinct configured bus: socketcan ones via ``link_info``; other interfaces are not checkable."""
    for (_iface, _channel), names in can_cfg.physical_buses().items():
        bus = can_cfg.buses[names[0]]
        label = "+".join(names)
        if bus.interface != "socketcan":
            report.add(
                "bus",
                "ok",
                f"bus {label}: {bus.interface}:{bus.channel} is not a kernel interface (opened at start)",
            )
            continue
        try:
            info = link_info(str(bus.channel))
        except RuntimeError as exc:
            report.add("bus", "fail", f"bus {label} ({bus.channel}): {exc}")
            continue
        check_link(label, str(bus.channel), bus.bitrate, info, report)


# ----------------------------------------------------------------------------------------------------- zenoh
def robot_configuration(can_cfg: CanConfig | None, service: ServiceConfig) -> tuple[bool, str]:
    """Does this configuration drive the real robot? ``[service] robot = true``, or clock "realtime" with a
    socketcan bus on a channel that is not a vcan (the robot's can0 / can1). Returns (robot, why)."""
    if service.robot:
        return True, "[service] robot = true"
    if service.clock == "realtime" and can_cfg is not None:
        real = [
            f"{n}={b.channel}"
            for n, b in can_cfg.buses.items()
            if b.interface == "socketcan" and not str(b.channel).startswith("vcan")
        ]
        if real:
            return True, f"clock realtime on real CAN interfaces ({', '.join(real)})"
    return False, "not a robot configuration"


def check_command_path(
    conf: Any, router_file: Path | None, robot: bool, why: str, report: CheckReport
) -> None:
    """The zenoh command path's authentication and access control (perception.zenoh_policy): failures on
    a robot configuration, one warning otherwise."""
    import zenoh

    router = None
    problems: list[str] = []
    if router_file is not None:
        try:
            router = view_of(zenoh.Config.from_file(str(router_file)))
        except Exception as exc:  # noqa: BLE001 - zenoh raises ZError for every config problem
            problems.append(f"zenoh router config {router_file}: {exc}")
    problems += command_path_problems(view_of(conf), router)
    if not problems:
        report.add(
            "security", "ok", "zenoh command path: TLS only, mutual TLS, access control by certificate"
        )
    elif robot:
        for p in problems:
            report.add("security", "fail", f"{p} ({why}: refused)")
    else:
        report.add(
            "security",
            "warn",
            f"zenoh command path not authenticated ({len(problems)} findings, e.g. {problems[0]}); "
            "acceptable off the robot only",
        )


def check_zenoh(
    config_file: Path,
    timeout_s: float,
    report: CheckReport,
    robot: tuple[bool, str] = (False, ""),
    router_file: Path | None = None,
) -> None:
    """Load the zenoh file and open a session with it (listen endpoints removed, so a running service's port
    is no obstacle); with connect endpoints, require a router or peer to be connected within the timeout."""
    try:
        import zenoh
    except ImportError as exc:
        report.add("zenoh", "fail", f"the zenoh package is not installed: {exc}")
        return
    if not config_file.is_file():
        report.add("zenoh", "fail", f"zenoh config {config_file}: no such file")
        return
    try:
        conf = zenoh.Config.from_file(str(config_file))
    except Exception as exc:  # zenoh raises ZError for every config problem
        report.add("zenoh", "fail", f"zenoh config {config_file}: {exc}")
        return
    try:
        multicast = json.loads(conf.get_json("scouting/multicast/enabled"))
    except Exception:
        multicast = None
    if multicast is not False:
        report.add("zenoh", "warn", f"{config_file.name}: multicast scouting is not disabled")
    check_command_path(conf, router_file, robot[0], robot[1], report)
    try:
        endpoints = json.loads(conf.get_json("connect/endpoints"))
    except Exception:
        endpoints = []
    if isinstance(endpoints, dict):
        mode = json.loads(conf.get_json("mode")) if conf.get_json("mode") else "peer"
        endpoints = endpoints.get(mode, [])
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/timeout_ms", str(int(timeout_s * 1000)))

    result: dict[str, Any] = {}

    def opener() -> None:
        try:
            session = zenoh.open(conf)
        except Exception as exc:
            result["error"] = exc
            return
        try:
            deadline = threading.Event()
            connected = False
            for _ in range(max(1, int(timeout_s / 0.05))):
                info = session.info
                if list(info.routers_zid()) or list(info.peers_zid()):
                    connected = True
                    break
                if not endpoints:
                    break
                deadline.wait(0.05)
            result["connected"] = connected
        finally:
            session.close()

    worker = threading.Thread(target=opener, daemon=True)
    worker.start()
    worker.join(timeout_s + 2.0)
    if worker.is_alive():
        report.add("zenoh", "fail", f"no zenoh session within {timeout_s:g} s ({config_file.name})")
    elif "error" in result:
        report.add("zenoh", "fail", f"cannot open a zenoh session with {config_file.name}: {result['error']}")
    elif endpoints and not result.get("connected"):
        report.add(
            "zenoh", "fail", f"zenoh: nothing reachable at {', '.join(endpoints)} within {timeout_s:g} s"
        )
    elif endpoints:
        report.add("zenoh", "ok", f"zenoh session open, connected via {', '.join(endpoints)}")
    else:
        report.add(
            "zenoh", "ok", f"zenoh session opens with {config_file.name} (no connect endpoints to reach)"
        )


# -------------------------------------------------------------------------------------------------- bus load
def check_busload(can_cfg: Any, dbc_folder: Path, report: CheckReport) -> str:
    """The bus-load table (as ``hil-gateway busload`` prints it); warn above 50 %."""
    from hil_gateway.can.busload import compute_busload, format_busload

    try:
        loads = compute_busload(can_cfg, dbc_folder)
    except (KeyError, ValueError, FileNotFoundError) as exc:
        report.add("busload", "fail", f"cannot estimate the bus load: {exc}")
        return ""
    for bl in loads:
        level = "warn" if bl.load > BUSLOAD_LIMIT else "ok"
        report.add(
            "busload",
            level,
            f"bus {'+'.join(bl.names)}: {bl.load * 100:.1f} % of {bl.bitrate / 1e6:g} Mbit/s",
        )
    return format_busload(loads, can_cfg)


# ------------------------------------------------------------------------------------------------ all checks
def run_checks(
    config: Path,
    dbc_folder: Path,
    zenoh_timeout_s: float,
    skip: set[str] | None = None,
    link_info: LinkInfo = ip_link_info,
) -> tuple[CheckReport, str]:
    """Run every check; returns the report and the bus-load table."""
    skip = skip or set()
    report = CheckReport()
    loaded = check_config(config, report)
    if "dbc" not in skip:
        check_dbc(loaded.can, dbc_folder, report)
    if loaded.can is not None and "buses" not in skip:
        check_buses(loaded.can, report, link_info)
    if loaded.service is not None and "zenoh" not in skip:
        svc = loaded.service
        check_zenoh(
            svc.zenoh_config_path(config.parent),
            zenoh_timeout_s,
            report,
            robot_configuration(loaded.can, svc),
            svc.zenoh_router_config_path(config.parent),
        )
    table = ""
    if loaded.can is not None and "busload" not in skip:
        table = check_busload(loaded.can, dbc_folder, report)
    return report, table
