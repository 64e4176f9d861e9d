"""Is the zenoh command path authenticated and access-controlled? (``hil-gateway check`` on the robot)

The gateway obeys ``{"command": "stop" | "resume"}`` on ``bitnaza/gateway/command`` from whoever can put
there. On the robot (README, "Security model of the command path") that must be only an operator whose
certificate the robot's CA signed:

1. the gateway's own zenoh configuration: TLS links only (``transport/link/protocols = ["tls"]``),
   connect endpoints ``tls/...`` only, no listen endpoints (nothing connects to the gateway directly,
   around the router's access control), mutual TLS with the CA, certificate and key set, multicast
   scouting and gossip off;
2. access control on the router the gateway connects to (``[zenoh] router_config``; or in the gateway's
   own configuration): enabled, ``default_permission = "deny"``, the router itself TLS-only with mutual
   TLS, and every policy that lets someone put on the command key names its subjects by certificate
   common name (a subject matched only by interface or link protocol is anyone who got a certificate,
   or anyone on that interface).

``command_path_problems`` returns what is missing, as sentences (empty: the path is authenticated).
The configurations are read through ``ConfigView``: key path -> the JSON value (None when unset).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from hil_gateway.perception.zenoh_link import KEY_COMMAND

ConfigView = Callable[[str], Any]


def view_of(conf: Any) -> ConfigView:
    """A ``ConfigView`` of a ``zenoh.Config`` (``get_json`` of a key path; None for a missing key)."""

    def get(key: str) -> Any:
        try:
            return json.loads(conf.get_json(key))
        except Exception:  # noqa: BLE001 - zenoh raises for an unknown key
            return None

    return get


def _endpoints(value: Any, mode: str | None) -> list[str]:
    if isinstance(value, dict):  # per-mode endpoints {router: [...], peer: [...], client: [...]}
        value = value.get(mode or "peer", [])
    return [str(e) for e in value] if isinstance(value, list) else []


def covers_command_key(key_expr: str) -> bool:
    """Does a rule's key expression match ``bitnaza/gateway/command``? (exact, or a ``/**`` prefix)"""
    k = str(key_expr)
    if k in (KEY_COMMAND, "**"):
        return True
    return k.endswith("/**") and (KEY_COMMAND + "/").startswith(k[:-2])


def _tls_problems(get: ConfigView, who: str, side: str) -> list[str]:
    out = []
    if get("transport/link/protocols") != ["tls"]:
        out.append(f'{who}: transport/link/protocols must be ["tls"] (got {get("transport/link/protocols")})')
    if get("transport/link/tls/enable_mtls") is not True:
        out.append(f"{who}: transport/link/tls/enable_mtls must be true (mutual TLS: certificates both ways)")
    for key in ("root_ca_certificate", f"{side}_certificate", f"{side}_private_key"):
        if not get(f"transport/link/tls/{key}"):
            out.append(f"{who}: transport/link/tls/{key} is not set")
    return out


def _acl_problems(get: ConfigView, who: str) -> list[str]:
    acl = get("access_control")
    if not isinstance(acl, dict) or acl.get("enabled") is not True:
        return [f"{who}: access_control is not enabled"]
    out = []
    if acl.get("default_permission") != "deny":
        out.append(f'{who}: access_control/default_permission must be "deny"')
    subjects = {s.get("id"): s for s in acl.get("subjects", []) if isinstance(s, dict)}
    command_rules = {
        r.get("id")
        for r in acl.get("rules", [])
        if isinstance(r, dict)
        and r.get("permission") == "allow"
        and "put" in r.get("messages", [])
        and "ingress" in r.get("flows", ["ingress", "egress"])
        and any(covers_command_key(k) for k in r.get("key_exprs", []))
    }
    for pol in acl.get("policies", []):
        if not isinstance(pol, dict) or not command_rules & set(pol.get("rules", [])):
            continue
        for sid in pol.get("subjects", []):
            subject = subjects.get(sid, {})
            if not subject.get("cert_common_names"):
                out.append(
                    f"{who}: policy {pol.get('id')!r} lets subject {sid!r} put on {KEY_COMMAND}, and that "
                    "subject is not named by certificate common names"
                )
    return out


def command_path_problems(gateway: ConfigView, router: ConfigView | None) -> list[str]:
    """What keeps the command path from being authenticated and access-controlled (module docstring)."""
    out: list[str] = []
    mode = gateway("mode")
    connect = _endpoints(gateway("connect/endpoints"), mode)
    listen = _endpoints(gateway("listen/endpoints"), mode)
    if not connect or any(not e.startswith("tls/") for e in connect):
        out.append(f"gateway zenoh config: connect endpoints must all be tls/... (got {connect})")
    if listen:
        out.append(
            f"gateway zenoh config: listen endpoints {listen}: others could connect to the gateway directly, "
            'around the router\'s access control (use mode "client" and no listen endpoints)'
        )
    out += _tls_problems(gateway, "gateway zenoh config", "connect")
    if gateway("scouting/multicast/enabled") is not False or gateway("scouting/gossip/enabled") is not False:
        out.append("gateway zenoh config: scouting/multicast and scouting/gossip must be disabled")
    gateway_acl = _acl_problems(gateway, "gateway zenoh config")
    if router is None:
        if gateway_acl:
            out.append(
                "no access control: set [zenoh] router_config to the zenoh router's configuration "
                "(deploy/zenoh-router.json5), or enable access_control in the gateway's own"
            )
        return out
    out += _tls_problems(router, "zenoh router config", "listen")
    out += _acl_problems(router, "zenoh router config")
    return out
