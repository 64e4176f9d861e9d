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
    sender_attachment,
    sender_label,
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
    assert obst == [b'{"schema_version": 1}'] and parse_command(cmds[0].payload) == "resume"
    assert cmds[0].sender == "anonymous"  # no attachment: the command still arrives, labelled so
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


def test_commands_carry_their_sender_and_oversize_payloads_are_counted_unstored(pair):
    gw, other = pair
    time.sleep(0.3)  # let the gateway's subscriptions reach the other session
    other.put(KEY_COMMAND, b'{"command": "stop"}', attachment=sender_attachment("operator.console-1"))
    pub = other.declare_publisher(KEY_COMMAND)
    time.sleep(0.2)
    pub.put(b'{"command": "resume"}', attachment=b"operator2", source_info=zenoh.SourceInfo(pub.id, 1))
    cmds: list = []
    assert _wait(lambda: cmds.extend(gw.commands.drain()) or len(cmds) >= 2, timeout_s=60.0)
    assert [c.sender for c in cmds] == ["operator.console-1", f"operator2@{str(other.zid())[:8]}"]

    def oversize_counted() -> bool:
        return gw.commands.rejected["oversize"] >= 1 and gw.obstacles.rejected["oversize"] >= 1

    # a 100 kB sample crosses the loopback link in pieces; on a loaded CI machine one was once not
    # delivered within 60 s, so the samples are sent again every 2 s until both were counted (the point:
    # an oversize payload that arrives is counted and never stored)
    deadline = time.monotonic() + 60.0
    while not oversize_counted() and time.monotonic() < deadline:
        other.put(KEY_COMMAND, b"x" * 5000)  # over MAX_COMMAND_BYTES
        other.put(KEY_OBSTACLES, b"y" * 100_000)  # over the obstacle cap
        _wait(oversize_counted, timeout_s=2.0)
    assert oversize_counted()
    assert gw.obstacles.drain() == [] and gw.commands.drain() == []
    pub.undeclare()


@pytest.mark.parametrize(
    ("attachment", "label"),
    [
        (None, "anonymous"),
        (b'{"sender": "perception.bitnaza"}', "perception.bitnaza"),
        (b"dashboard", "dashboard"),
        (b'{"sender": 5}', "anonymous"),
        (b'{"sender": "a b"}', "anonymous"),  # not a label: spaces
        (b"\xff\xfe", "anonymous"),
        (b"[" * 200, "anonymous"),
        (b"x" * 300, "anonymous"),  # over MAX_ATTACHMENT_BYTES: not read
    ],
)
def test_sender_labels_are_total_and_bounded(attachment, label):
    assert sender_label(attachment) == label
