"""Reading trace files: every format python-can reads, including ``candump -l`` and ``can.logger`` output.

``candump -l`` writes ``(1718000000.123456) can0 181#0102...`` lines into ``candump-<date>.log``;
python-can's ``CanutilsLogReader`` reads exactly that (and ``candump -L``). ``python -m can.logger``
writes by extension like our recorder, so its files read the same way.

What :func:`read_trace` evens out between the formats (docs/traces.md "Trace formats"):

- ``.trc``: python-can numbers the channels from 1 (PEAK's bus numbers); they come out 0-based, as the
  numbers of ``.blf``, ``.asc`` and ``.mf4`` do (channel 0 = the first wire, ``can0``).
- ``.asc``: python-can gives times relative to the first frame; they come out absolute, from the exact
  start in the trace's bus map when there is one, else from the file's trigger block (to the millisecond).
- A file that cannot be parsed (corrupt, truncated, not that format) or needs a missing package (``.mf4``
  without asammdf) ends in one :class:`TraceError` line naming the file, never a traceback.
"""

from __future__ import annotations

import gc
import pathlib
import sys
from collections.abc import Iterator

import can

from hil_gateway.errors import HilError
from hil_gateway.traces.busmap import RELATIVE_TIME_FORMATS, BusMap, BusMapError, read_bus_map, trace_suffix


class TraceError(HilError):
    """A trace file cannot be opened or parsed (the message says which and why)."""


def check_readable(path: str | pathlib.Path) -> pathlib.Path:
    """Raise TraceError unless ``path`` exists and has a format python-can reads (with what it needs)."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise TraceError(f"{p}: no such trace file")
    suffix = trace_suffix(p)
    if suffix not in can.io.player.MESSAGE_READERS:
        known = ", ".join(sorted(can.io.player.MESSAGE_READERS))
        raise TraceError(f"{p.name}: unknown trace format {suffix or '(no extension)'!r} (readable: {known})")
    if suffix == ".mf4":
        try:
            import asammdf  # noqa: F401
        except ImportError:
            raise TraceError(
                f"{p.name}: reading .mf4 needs the asammdf package (pip install 'hil-gateway[mf4]')"
            ) from None
    return p


def trace_bus_map(path: str | pathlib.Path) -> BusMap | None:
    """The trace's bus map (sidecar or embedded), None for a foreign trace; TraceError if malformed."""
    try:
        return read_bus_map(path)
    except BusMapError as exc:
        raise TraceError(str(exc)) from None


def _reader(p: pathlib.Path, suffix: str, bus_map: BusMap | None):
    if suffix in RELATIVE_TIME_FORMATS:
        if bus_map is not None and bus_map.time_origin_s is not None:
            return can.LogReader(p, relative_timestamp=True), bus_map.time_origin_s
        return can.LogReader(p, relative_timestamp=False), 0.0
    return can.LogReader(p), 0.0


def read_trace(path: str | pathlib.Path, bus_map: BusMap | None | bool = True) -> Iterator[can.Message]:
    """Iterate over the frames of a trace file, in file order (channels and times evened out, see above).

    ``bus_map``: True reads the trace's own map (for the exact ``.asc`` start), or give one, or None.
    Anything the python-can reader cannot parse ends the iteration with TraceError naming the file and
    the number of frames read before.
    """
    p = check_readable(path)
    suffix = trace_suffix(p)
    bmap = trace_bus_map(p) if bus_map is True else (bus_map or None)
    one_based = suffix == ".trc"
    n = 0
    failed: BaseException | None = None
    try:
        reader, origin = _reader(p, suffix, bmap)
        with reader:
            for msg in reader:
                if one_based and isinstance(msg.channel, int):
                    msg.channel -= 1
                if origin:
                    msg.timestamp += origin
                n += 1
                yield msg
    except TraceError:
        raise
    except Exception as exc:  # noqa: BLE001 - any parser failure (struct.error, zlib.error, ...) is one line
        failed = exc
    if failed is not None:
        what = str(failed).strip().splitlines()[0] if str(failed).strip() else ""
        message = (
            f"{p.name}: cannot parse the trace after frame {n} (corrupt or not a {suffix} file): "
            f"{type(failed).__name__}{': ' + what if what else ''}"
        )
        _release_quietly(failed)
        del failed
        raise TraceError(message)


def _release_quietly(exc: BaseException) -> None:
    """Drop what a failed reader left behind (asammdf's half-built MDF object complains from ``__del__``
    when it is collected): its traceback is cleared with the unraisable-exception hook silenced."""
    hook = sys.unraisablehook
    sys.unraisablehook = lambda _unraisable: None
    try:
        exc.__traceback__ = None  # the frames of the failed reader, and what they hold, go with it
        exc.__context__ = None
        gc.collect()
    finally:
        sys.unraisablehook = hook


def count_frames(path: str | pathlib.Path) -> int:
    """Number of frames in a trace (reads it once; used for the progress bar's total)."""
    return sum(1 for _ in read_trace(path, bus_map=None))
