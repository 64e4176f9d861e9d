"""Gateway zenoh endpoints on loopback: obstacles, perception liveliness, commands in; status out."""

from __future__ import annotations

import json
import socket
import time

import pytest
import zenoh

from hil_gateway.perception.zenoh_link import (
    KEY_COMMAND,
    KEY_OBSTACLES,
    KEY_PERCEPTION_ALIVE,
    KEY_STATUS,
    GatewayZenoh,
    ZenohConfigError,
    load_config,
    parse_command,
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(pred, timeout_s=5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture
def pair():
    port = _free_port()
    gw = GatewayZenoh.open(load_config(listen=[f"tcp/127.0.0.1:{port}"]))
    other = zenoh.open(load_config(listen=[], connect=[f"tcp/127.0.0.1:{port}"]))
    yield gw, other
    other.close()
    gw.close()


def test_shipped_config_is_a_loopback_peer_without_multicast():
    conf = load_config()
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_missing_or_broken_config_is_a_clear_error(tmp_path):
    with pytest.raises(ZenohConfigError, match="does not exist"):
        load_config(tmp_path / "nope.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ZenohConfigError, match="bad.json5"):
        load_config(bad)


def test_obstacles_commands_liveliness_and_status(pair):
    gw, other = pair
    statuses = []
    sub = other.declare_subscriber(KEY_STATUS, lambda s: statuses.append(json.loads(s.payload.to_bytes())))
    token = other.liveliness().declare_token(KEY_PERCEPTION_ALIVE + "/test")
    seen: list = []
    assert _wait(lambda: seen.extend(gw.liveliness.drain()) or seen)
    assert seen == [(KEY_PERCEPTION_ALIVE + "/test", True)]
    other.put(KEY_OBSTACLES, b'{"schema_version": 1}')
    other.put(KEY_COMMAND, b'{"command": "resume"}')
    obst: list = []
    cmds: list = []
    assert _wait(
        lambda: obst.extend(gw.obstacles.drain()) or cmds.extend(gw.commands.drain()) or (obst and cmds)
    )
    assert obst == [b'{"schema_version": 1}'] and parse_command(cmds[0]) == "resume"
    time.sleep(0.2)  # let the status subscription propagate before publishing
    gw.publish_status({"mode": "running", "gamma": 1})
    assert _wait(lambda: statuses)
    assert statuses[0] == {"mode": "running", "gamma": 1}
    token.undeclare()
    seen.clear()
    assert _wait(lambda: seen.extend(gw.liveliness.drain()) or seen)
    assert seen == [(KEY_PERCEPTION_ALIVE + "/test", False)]
    sub.undeclare()


@pytest.mark.parametrize("payload", [b"resume", b'{"command": "explode"}', b"[]", b"\xff"])
def test_bad_commands_are_rejected(payload):
    with pytest.raises(ValueError):
        parse_command(payload)
