"""The codec's byte-aligned fast path (``struct``) packs and unpacks every DBC message exactly as cantools."""

from __future__ import annotations

import numpy as np

from hil_gateway.can.codec import TEMPLATES, byte_aligned_struct, codec_view, load_dbc_messages


def _random_raw(message, rng) -> dict[str, int]:
    out = {}
    for sig in message.signals:
        lo, hi = (
            (-(2 ** (sig.length - 1)), 2 ** (sig.length - 1) - 1) if sig.is_signed else (0, 2**sig.length - 1)
        )
        out[sig.name] = int(rng.integers(lo, hi, endpoint=True))
    return out


def test_struct_path_agrees_with_cantools_on_every_message():
    rng = np.random.default_rng(7)
    msgs = load_dbc_messages()
    fast = 0
    for name, message in msgs.items():
        view = codec_view(message)
        names, st = byte_aligned_struct(view)
        if st is None:
            continue
        fast += 1
        assert st.size == view.length, name
        for _ in range(50):
            data = rng.integers(0, 256, view.length, dtype=np.uint8).tobytes()
            want = view.decode(data, decode_choices=False, scaling=False)
            assert dict(zip(names, st.unpack(data), strict=True)) == want, name
            raw = _random_raw(view, rng)
            assert st.pack(*[raw[n] for n in names]) == bytes(
                view.encode(raw, scaling=False, padding=False, strict=False)
            ), name
    # every template the control loop moves at 50 Hz has the fast path; the INS frames (40-bit fields) do not
    views = {t: codec_view(msgs[t]) for t in TEMPLATES}
    assert byte_aligned_struct(views["DRIVE1_TPDO1"])[1] is not None
    assert byte_aligned_struct(views["DRIVE1_TPDO2"])[1] is not None
    assert byte_aligned_struct(views["LEG1_CYL1_TPDO1"])[1] is not None
    assert byte_aligned_struct(views["INSPVACMP"])[1] is None
    assert fast >= 10
