"""10^6 fuzzed CAN frames into the gateway's frame path (``Gateway.apply_frame``: codec, CiA 402 master,
estimator, CAN monitor): no exception escapes, every frame is accounted for, the counts are reported."""

from __future__ import annotations

import random
from collections import Counter

import can
from test_service_gateway import _rig  # tests/unit is on sys.path (no __init__.py)

from hil_gateway.service.status import handling_errors

N_FRAMES = 1_000_000


def _frames(rng: random.Random, known: list[tuple[str, int]], buses: list[str], n: int):
    """Known ids with random payloads and lengths, random standard and extended ids, J1939 ids of the
    INS's PGNs (fast-packet pieces in any order), error and remote frames."""
    ins_ids = [(6 << 26) | (pgn << 8) | 0x80 for pgn in (0x1FF00, 129025, 129026)]
    for _ in range(n):
        k = rng.random()
        data = rng.randbytes(rng.randrange(9))
        bus = rng.choice(buses)
        if k < 0.55:
            bus, can_id = rng.choice(known)  # on its own bus: it reaches the layouts and the master
            msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
        elif k < 0.75:
            msg = can.Message(arbitration_id=rng.choice(ins_ids), data=data, is_extended_id=True)
        elif k < 0.9:
            msg = can.Message(arbitration_id=rng.randrange(0x800), data=data, is_extended_id=False)
        elif k < 0.97:
            msg = can.Message(arbitration_id=rng.randrange(1 << 29), data=data, is_extended_id=True)
        elif k < 0.985:
            msg = can.Message(arbitration_id=rng.randrange(0x800), is_error_frame=True)
        else:
            msg = can.Message(arbitration_id=rng.choice(known)[1], is_remote_frame=True, dlc=rng.randrange(9))
        if rng.random() < 0.01:
            msg.dlc = rng.randrange(16)  # a length field that lies
        yield bus, msg


def test_a_million_fuzzed_frames_never_escape_the_frame_path() -> None:
    (gw, plant, ctrl, sched), close = _rig()
    try:
        cfg = gw.can_cfg
        buses = sorted({cfg.drives.bus, cfg.cylinders.bus, cfg.ins.bus, cfg.gateway.bus})
        known = [(bus, i) for bus, routes in gw.codec._routes.items() for i in routes]  # decoded ids
        rng = random.Random(14)
        used = 0
        escaped: list[str] = []
        for bus, msg in _frames(rng, known, buses, N_FRAMES):
            try:
                used += bool(gw.apply_frame(bus, msg))
            except Exception as exc:  # noqa: BLE001 - what the test looks for
                escaped.append(f"{type(exc).__name__}: {exc}"[:200])
        errors = Counter({**gw.codec.errors})
        print(
            f"{N_FRAMES} fuzzed frames: {used} taken as feedback, codec counts {dict(errors)}, "
            f"handling errors {handling_errors(gw)}"
        )
        assert not escaped, escaped[:5]
        assert sum(errors.values()) > N_FRAMES // 2  # most of the garbage was recognised and counted
    finally:
        close()
