"""Bus specifications on the command line: ``[RECORDED=][INTERFACE:]CHANNEL[,key=value...]``.

Examples: ``can0`` (socketcan), ``socketcan:can1``, ``virtual:bench0``, ``pcan:PCAN_USBBUS1,bitrate=1000000``,
and for ``play`` a routing prefix as ``canplayer`` has: ``can0=socketcan:vcan0`` sends the frames
recorded on channel ``can0`` to ``vcan0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import can

DEFAULT_INTERFACE = "socketcan"


@dataclass(frozen=True)
class BusSpec:
    """One bus to open.

    Attributes:
        interface: python-can interface name (``socketcan``, ``virtual``, ``pcan``, ...).
        channel: channel on that interface (``can0``, ...).
        options: extra keyword arguments for ``can.Bus`` (``bitrate`` etc., ints where they parse).
        recorded: for ``play``: the recorded channel whose frames go to this bus (None: all frames).
    """

    interface: str
    channel: str
    options: dict[str, object] = field(default_factory=dict)
    recorded: str | None = None

    def open(self, **extra: object) -> can.BusABC:
        """Open the bus with python-can (raises can.CanError / OSError when it cannot)."""
        return can.Bus(interface=self.interface, channel=self.channel, **{**self.options, **extra})

    def __str__(self) -> str:
        prefix = f"{self.recorded}=" if self.recorded else ""
        return f"{prefix}{self.interface}:{self.channel}"


def _value(text: str) -> object:
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    try:
        return int(text, 0)
    except ValueError:
        return text


def parse_bus_spec(
    text: str, allow_routing: bool = False, default_interface: str = DEFAULT_INTERFACE
) -> BusSpec:
    """Parse one ``--channel`` value (see module docstring; ``default_interface`` where it names none).
    Raises ValueError with the reason."""
    spec = text.strip()
    if not spec:
        raise ValueError("empty bus specification")
    recorded = None
    head = spec.split(",", 1)[0]
    if "=" in head:
        if not allow_routing:
            raise ValueError(f"{text!r}: a RECORDED=... routing prefix only makes sense for 'play'")
        recorded, spec = spec.split("=", 1)
        if not recorded:
            raise ValueError(f"{text!r}: empty recorded channel before '='")
    main, *opts = spec.split(",")
    if ":" in main:
        interface, channel = main.split(":", 1)
    else:
        interface, channel = default_interface, main
    if not interface or not channel:
        raise ValueError(f"{text!r}: expected [INTERFACE:]CHANNEL, e.g. socketcan:can0")
    if interface not in can.VALID_INTERFACES:
        raise ValueError(f"{text!r}: unknown python-can interface {interface!r}")
    options: dict[str, object] = {}
    for opt in opts:
        if "=" not in opt:
            raise ValueError(f"{text!r}: option {opt!r} is not key=value")
        key, value = opt.split("=", 1)
        options[key.strip()] = _value(value.strip())
    return BusSpec(interface=interface, channel=channel, options=options, recorded=recorded)
