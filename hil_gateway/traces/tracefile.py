"""Reading trace files: every format python-can reads, including ``candump -l`` and ``can.logger`` output.

``candump -l`` writes ``(1718000000.123456) can0 181#0102...`` lines into ``candump-<date>.log``;
python-can's ``CanutilsLogReader`` reads exactly that (and ``candump -L``). ``python -m can.logger``
writes by extension like our recorder, so its files read the same way.
"""

from __future__ import annotations

import pathlib
from collections.abc import Iterator

import can

from hil_gateway.errors import HilError
from hil_gateway.traces.record import trace_suffix


class TraceError(HilError):
    """A trace file cannot be opened or parsed (the message says which and why)."""


def check_readable(path: str | pathlib.Path) -> pathlib.Path:
    """Raise TraceError unless ``path`` exists and has a format python-can reads."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise TraceError(f"{p}: no such trace file")
    suffix = trace_suffix(p)
    if suffix not in can.io.player.MESSAGE_READERS:
        known = ", ".join(sorted(can.io.player.MESSAGE_READERS))
        raise TraceError(f"{p.name}: unknown trace format {suffix or '(no extension)'!r} (readable: {known})")
    return p


def read_trace(path: str | pathlib.Path) -> Iterator[can.Message]:
    """Iterate over the frames of a trace file, in file order.

    A line or block the python-can reader cannot parse ends the iteration with TraceError naming the
    file and the frame number.
    """
    p = check_readable(path)
    n = 0
    try:
        with can.LogReader(p) as reader:
            for msg in reader:
                n += 1
                yield msg
    except TraceError:
        raise
    except (ValueError, IndexError, KeyError, OSError, EOFError) as exc:
        raise TraceError(
            f"{p.name}: cannot parse the trace after frame {n}: {type(exc).__name__}: {exc}"
        ) from exc


def count_frames(path: str | pathlib.Path) -> int:
    """Number of frames in a trace (reads it once; used for the progress bar's total)."""
    return sum(1 for _ in read_trace(path))
