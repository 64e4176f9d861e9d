"""The shipped zenoh router configuration: zenoh accepts it, and its TLS + access control do what it says.

The end-to-end test runs the router from deploy/zenoh-router.json5 (only its certificate paths and listen
endpoint changed to a test CA and a loopback port) and clients from deploy/zenoh-*.json5 with certificates
whose common names are perception.bitnaza, gateway.bitnaza and an intruder's: every one of them is linked
to the router and the intruder's allowed traffic (a subscription) gets through, yet only perception's
obstacle events, only the gateway's status and only perception's liveliness token reach a subscriber; a
client whose certificate a foreign CA signed (with perception's common name) and a plain-TCP client never
get a link.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


@pytest.mark.parametrize("name", ["zenoh-router.json5", "zenoh-gateway.json5", "zenoh-perception.json5"])
def test_zenoh_parses_the_shipped_configs(name):
    cfg = zenoh.Config.from_file(str(DEPLOY / name))
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("transport/link/protocols")) == ["tls"]
    if name == "zenoh-router.json5":
        assert json.loads(cfg.get_json("mode")) == "router"
        assert json.loads(cfg.get_json("access_control/enabled")) is True
        assert json.loads(cfg.get_json("access_control/default_permission")) == "deny"
        assert json.loads(cfg.get_json("transport/link/tls/enable_mtls")) is True


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _make_pki(d: Path, names: list[str]) -> None:
    """A test CA and one EC P-256 certificate per name (CN = name, SAN = 127.0.0.1)."""
    _openssl(
        "req",
        "-x509",
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
        "-keyout",
        "ca-key.pem",
        "-out",
        "ca.pem",
        "-subj",
        "/CN=bitnaza-test-ca",
        "-days",
        "2",
        cwd=d,
    )
    (d / "ext.cnf").write_text(
        "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\n"
        "extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=IP:127.0.0.1\n"
    )
    for name in names:
        _openssl(
            "req",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-keyout",
            f"{name}-key.pem",
            "-out",
            f"{name}.csr",
            "-subj",
            f"/CN={name}",
            cwd=d,
        )
        _openssl(
            "x509",
            "-req",
            "-in",
            f"{name}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca-key.pem",
            "-CAcreateserial",
            "-out",
            f"{name}.pem",
            "-days",
            "2",
            "-extfile",
            "ext.cnf",
            cwd=d,
        )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _client(d: Path, template: str, cn: str, port: int):
    cfg = zenoh.Config.from_file(str(DEPLOY / template))
    cfg.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(d / "ca.pem")))
    cfg.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(d / f"{cn}.pem")))
    cfg.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(d / f"{cn}-key.pem")))
    return zenoh.open(cfg)


def _make_ca(d: Path, name: str) -> None:
    """A CA (``{name}.pem`` / ``{name}-key.pem``) in ``d``."""
    _openssl(
        "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", f"{name}-key.pem", "-out", f"{name}.pem", "-subj", f"/CN={name}", "-days", "2", cwd=d,
    )  # fmt: skip


def _sign(d: Path, cn: str, ca: str, out: str) -> None:
    """A certificate with common name ``cn`` signed by CA ``ca``, written as ``{out}.pem`` / ``-key.pem``."""
    _openssl(
        "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", f"{out}-key.pem", "-out", f"{out}.csr", "-subj", f"/CN={cn}", cwd=d,
    )  # fmt: skip
    _openssl(
        "x509", "-req", "-in", f"{out}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}-key.pem", "-CAcreateserial",
        "-out", f"{out}.pem", "-days", "2", "-extfile", "ext.cnf", cwd=d,
    )  # fmt: skip


def _connected(session, timeout_s: float = 5.0) -> bool:
    """The session is linked to the router (its zenoh id is among the session's routers)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if list(session.info.routers_zid()):
            return True
        time.sleep(0.05)
    return False


def _open_or_none(cfg):
    """A session, or None when zenoh refuses to open it (a client whose router refuses the link)."""
    try:
        return zenoh.open(cfg)
    except Exception:  # noqa: BLE001 - zenoh raises ZError when the client cannot connect
        return None


@pytest.mark.skipif(
    shutil.which("openssl") is None, reason="openssl not installed (needed to make test certificates)"
)
def test_router_acl_lets_only_perception_publish_obstacles_and_only_the_gateway_publish_status(tmp_path):
    """Positive controls first (every client is connected; the intruder's allowed traffic, a subscription,
    gets through), then the denials: forged puts, a forged liveliness token; and two clients that never
    get in at all: one with a certificate from a foreign CA (same common name as perception), one on plain
    TCP."""
    names = ["router", "perception.bitnaza", "gateway.bitnaza", "intruder.bitnaza", "dashboard.bitnaza"]
    _make_pki(tmp_path, names)
    _make_ca(tmp_path, "foreign-ca")
    _sign(tmp_path, "perception.bitnaza", "foreign-ca", "foreign-perception")
    port = _free_port()
    rcfg = zenoh.Config.from_file(str(DEPLOY / "zenoh-router.json5"))
    rcfg.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    rcfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(tmp_path / "ca.pem")))
    rcfg.insert_json5("transport/link/tls/listen_certificate", json.dumps(str(tmp_path / "router.pem")))
    rcfg.insert_json5("transport/link/tls/listen_private_key", json.dumps(str(tmp_path / "router-key.pem")))
    sessions = []
    got: list[tuple[str, str]] = []
    intruder_got: list[tuple[str, str]] = []
    alive: list[tuple[str, str]] = []
    lock = threading.Lock()

    def collect(into):
        def on_sample(sample) -> None:
            with lock:
                into.append((str(sample.key_expr), sample.payload.to_string()))

        return on_sample

    def on_alive(sample) -> None:
        with lock:
            alive.append((str(sample.key_expr), str(sample.kind)))

    def wait_for(item, into=got, timeout_s: float = 10.0) -> bool:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            with lock:
                if item in into:
                    return True
            time.sleep(0.02)
        return False

    try:
        sessions.append(zenoh.open(rcfg))
        dash = _client(tmp_path, "zenoh-gateway.json5", "dashboard.bitnaza", port)
        sessions.append(dash)
        sub = dash.declare_subscriber("bitnaza/**", collect(got))
        live_sub = dash.liveliness().declare_subscriber("bitnaza/**", on_alive, history=True)
        perception = _client(tmp_path, "zenoh-perception.json5", "perception.bitnaza", port)
        gateway = _client(tmp_path, "zenoh-gateway.json5", "gateway.bitnaza", port)
        intruder = _client(tmp_path, "zenoh-perception.json5", "intruder.bitnaza", port)
        sessions += [perception, gateway, intruder]
        # positive control 1: every client (the intruder too) is linked to the router
        assert all(_connected(s) for s in (dash, perception, gateway, intruder))
        # positive control 2: the intruder's allowed traffic gets through: it may subscribe, and receives
        intruder_sub = intruder.declare_subscriber("bitnaza/gateway/status", collect(intruder_got))
        time.sleep(0.5)  # let the subscribers' declarations reach every client

        # allowed publications arrive (retry until routing is settled: declarations propagate asynchronously)
        ok_obstacle = ("bitnaza/perception/obstacles", "from perception")
        ok_status = ("bitnaza/gateway/status", "from gateway")
        for _ in range(20):
            perception.put(*ok_obstacle)
            gateway.put(*ok_status)
            if wait_for(ok_obstacle, timeout_s=0.5) and wait_for(ok_status, timeout_s=0.5):
                break
        assert wait_for(ok_obstacle) and wait_for(ok_status), got
        assert wait_for(ok_status, intruder_got), intruder_got  # the intruder is in, and hears the gateway

        # liveliness: perception's token is seen, the intruder's forged one under perception's key is not
        token = perception.liveliness().declare_token("bitnaza/perception/alive/perception")
        forged_token = intruder.liveliness().declare_token("bitnaza/perception/alive/intruder")
        gw_token = gateway.liveliness().declare_token("bitnaza/gateway/alive")
        assert wait_for(("bitnaza/perception/alive/perception", "SampleKind.PUT"), alive)
        assert wait_for(("bitnaza/gateway/alive", "SampleKind.PUT"), alive)

        # denied publications: each followed, on the same session, by an allowed one; once that arrives, the
        # denied one would have arrived before it (one ordered link per session)
        gateway.put("bitnaza/perception/obstacles", "forged by gateway")
        gateway.put("bitnaza/gateway/status", "marker gateway")
        perception.put("bitnaza/gateway/status", "forged by perception")
        perception.put("bitnaza/perception/obstacles", "marker perception")
        intruder.put("bitnaza/perception/obstacles", "forged by intruder")
        intruder.put("bitnaza/gateway/status", "forged by intruder")
        intruder.put("bitnaza/gateway/command", "forged by intruder")
        assert wait_for(("bitnaza/gateway/status", "marker gateway"))
        assert wait_for(("bitnaza/perception/obstacles", "marker perception"))

        # clients that never get in: a certificate from a foreign CA (perception's common name), plain TCP
        foreign = zenoh.Config.from_file(str(DEPLOY / "zenoh-perception.json5"))
        foreign.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
        foreign.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(tmp_path / "ca.pem")))
        foreign.insert_json5(
            "transport/link/tls/connect_certificate", json.dumps(str(tmp_path / "foreign-perception.pem"))
        )
        foreign.insert_json5(
            "transport/link/tls/connect_private_key", json.dumps(str(tmp_path / "foreign-perception-key.pem"))
        )
        plain = zenoh.Config()
        plain.insert_json5("mode", '"client"')
        plain.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        plain.insert_json5("scouting/multicast/enabled", "false")
        for name, cfg in (("foreign CA", foreign), ("plain TCP", plain)):
            outsider = _open_or_none(cfg)  # a client that cannot link to its router does not open (measured)
            if outsider is not None:
                sessions.append(outsider)
                assert not _connected(outsider, timeout_s=2.0), f"{name} client got a link to the router"
                outsider.put("bitnaza/perception/obstacles", f"forged by {name}")
                outsider.put("bitnaza/gateway/command", f"forged by {name}")

        time.sleep(1.0)  # the intruder and the outsiders have no allowed publication to order against
        with lock:
            forged = [item for item in got if item[1].startswith("forged")]
            tokens = [key for key, _ in alive]
        assert forged == []
        assert "bitnaza/perception/alive/intruder" not in tokens, alive
        for t in (token, forged_token, gw_token):
            t.undeclare()
        intruder_sub.undeclare()
        live_sub.undeclare()
        sub.undeclare()
    finally:
        for s in reversed(sessions):
            s.close()
