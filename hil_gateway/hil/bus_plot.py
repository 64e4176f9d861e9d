"""bus.png and legs.png of a demo run: bus load and frame errors over mission time, cylinder set-points
against the positions the cylinders report (issue 12, item 4).

Bus load comes from the run's CAN trace (every frame's worst-case bits, ``can.busload.frame_bits``, per
wire and control cycle, counted from SYNC to SYNC, against the wire's bit rate, in 5-cycle means); frame
errors, cylinders and mission time from the gateway's cycle records (``CycleRecord.frame_errors``,
``cylinder_target_m``, ``cylinder_position_m``).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from hil_gateway.can.busload import frame_bits
from hil_gateway.hil.report import save_titled
from hil_gateway.service.record import CycleRecord
from hil_gateway.traces.decode import trace_buses
from hil_gateway.traces.tracefile import read_trace

WINDOW_CYCLES = 5
"""Bus-load window, control cycles (100 ms at 20 ms)."""
SYNC_ID = 0x080


class BusRecordLog:
    """A gateway hook that keeps what the bus and legs plots need of each cycle record."""

    def __init__(self) -> None:
        self.t_s: list[float] = []
        self.mission_t_s: list[float] = []
        self.frame_errors: list[dict[str, int]] = []
        self.cyl_target_m: list[np.ndarray] = []
        self.cyl_position_m: list[np.ndarray] = []

    def __call__(self, rec: CycleRecord) -> None:
        self.t_s.append(rec.t_s)
        self.mission_t_s.append(rec.mission_t_s)
        self.frame_errors.append(dict(rec.frame_errors))
        self.cyl_target_m.append(rec.cylinder_target_m)
        self.cyl_position_m.append(rec.cylinder_position_m)


def bus_load_per_cycle(trace: Path, bitrate_bps: dict[str, int], sync_channel: str, period_s: float):
    """{channel: load % per control cycle} of a trace, cycle k being the frames from the k-th SYNC on
    ``sync_channel`` to the next (the gateway sends SYNC k in its cycle k, so k indexes its cycle records
    too; a trace's own time stamps are wall clock in lockstep runs). ``bitrate_bps``: channel (a string, as
    ``read_trace`` gives it) -> bit rate; others 1 Mbit/s."""
    bits: dict[str, dict[int, int]] = defaultdict(lambda: defaultdict(int))
    k = -1
    for msg in read_trace(trace):
        if msg.is_error_frame:
            continue
        ch = str(msg.channel)
        if ch == sync_channel and msg.arbitration_id == SYNC_ID and not msg.is_extended_id:
            k += 1
        if k >= 0:
            bits[ch][k] += frame_bits(min(len(msg.data), 8), msg.is_extended_id)
    out = {}
    for ch, per in bits.items():
        load = np.zeros(max(per) + 1)
        for i, b in per.items():
            load[i] = b
        out[ch] = 100.0 * load / (float(bitrate_bps.get(ch, 1_000_000)) * period_s)
    return out


def write_bus_plots(
    log: BusRecordLog, trace: Path | None, can_cfg: Any, out_dir: Path, title: str
) -> list[Path]:
    """bus.png (load per wire and cumulative frame errors per reason over mission time) and legs.png
    (cylinder set-point and position per leg). Mission time: the run clock minus its value when the
    mission started (the first record with a mission time above 0, less that time)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    t = np.asarray(log.t_s, float)
    mt = np.asarray(log.mission_t_s, float)
    started = np.flatnonzero(mt > 0.0)
    offset = float(t[started[0]] - mt[started[0]]) if len(started) else 0.0
    tm = t - offset
    paths = []

    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    if trace is not None and Path(trace).is_file():
        wires = trace_buses(trace, can_cfg).wires()  # the trace's own channels
        names = {ch: buses for ch, buses in wires}
        rates = {ch: max(can_cfg.buses[b].bitrate for b in buses) for ch, buses in wires if buses}
        sync_bus = can_cfg.sync_buses()[0]
        sync_ch = next((ch for ch, buses in wires if sync_bus in buses), str(can_cfg.buses[sync_bus].channel))
        per_cycle = bus_load_per_cycle(Path(trace), rates, sync_ch, can_cfg.control_period_s)
        for ch, load in sorted(per_cycle.items()):
            n = min(len(load), len(tm)) // WINDOW_CYCLES * WINDOW_CYCLES
            if n == 0:
                continue
            mean = load[:n].reshape(-1, WINDOW_CYCLES).mean(axis=1)
            label = f"{ch} ({', '.join(names[ch])})" if names.get(ch) and names[ch] != [ch] else ch
            ax[0].plot(tm[:n:WINDOW_CYCLES], mean, lw=0.9, label=label)
        ax[0].legend(fontsize=8)
    else:
        ax[0].set_title("no CAN trace recorded: no bus load", fontsize=9)
    ax[0].set_ylabel(f"bus load [%] ({WINDOW_CYCLES}-cycle means)")
    reasons = sorted({r for d in log.frame_errors for r in d})
    for r in reasons:
        ax[1].step(tm, [d.get(r, 0) for d in log.frame_errors], where="post", label=r)
    if reasons:
        ax[1].legend(fontsize=8)
    else:
        ax[1].set_title("no frame errors", fontsize=9)
    ax[1].set_ylabel("frame errors so far")
    ax[1].set_xlabel("mission time [s]")
    for x in ax:
        x.grid(True, alpha=0.3)
    paths.append(save_titled(fig, f"CAN: {title}", out_dir / "bus.png", plt))

    if log.cyl_target_m:
        tgt = np.stack(log.cyl_target_m)
        pos = np.stack(log.cyl_position_m)
        fig, ax = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
        for leg in range(4):
            for c in range(6):
                color = f"C{c}"
                ax[leg].plot(tm, 1e3 * tgt[:, leg, c], "--", color=color, lw=0.8)
                ax[leg].plot(tm, 1e3 * pos[:, leg, c], color=color, lw=0.9, label=f"cyl {c + 1}")
            ax[leg].set_ylabel(f"leg {leg + 1} [mm]")
            ax[leg].grid(True, alpha=0.3)
        ax[0].legend(
            fontsize=7, ncol=6, title="solid: reported position, dashed: set-point", title_fontsize=7
        )
        ax[3].set_xlabel("mission time [s]")
        paths.append(save_titled(fig, f"Cylinder elongations: {title}", out_dir / "legs.png", plt))
    return paths
