"""Command -> frames: torque RPDOs, cylinder RPDOs (leg_ik), the GATEWAY_STATUS frame (docs/service.md).

Step 7 of the gateway cycle. Every RPDO carries the CiA 402 master's controlword for its node; a drive
that does not report OPERATION ENABLED is sent zero torque. Cylinder targets are ``leg_ik`` of the planned
track, body raise and steering, clipped to the stroke; until the controller plans, the cylinders are held
where they are. An encoder refusing a value (out of range) is counted, nothing is sent for that frame.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import Any

import can
import numpy as np

from hil_gateway.can.buses import BusSet
from hil_gateway.control.types import ControlCommand
from hil_gateway.model.stewart import LegGeometry, LegPose, LegsIkSolver, clip_to_stroke
from hil_gateway.service.cia402_master import Cia402Master

# controller behaviour name -> GATEWAY_STATUS Behaviour (docs/can-interface.md; the frame has fewer names,
# unknown -> "other")
STATUS_BEHAVIOUR = {
    "track": "track",
    "widen": "widen",
    "wide": "widen",
    "restore": "restore",
    "raise": "raise",
    "raised": "raise",
    "lower": "restore",
    "bypass": "bypass",
    "stop": "hold",
    "hold": "hold",
}
STATUS_SOLVE_MAX_S = 6.5  # largest solve time the GATEWAY_STATUS SolveTime signal carries, s


def status_frame_fields(
    command: ControlCommand | None, last_command: ControlCommand | None, running: bool
) -> tuple[int, str, float, bool]:
    """GATEWAY_STATUS (Gamma, Behaviour, solve time s, solver ok) from this cycle's command (or the last
    one when the controller did not step); Behaviour is "hold" outside running."""
    cmd = command or last_command
    behaviour = STATUS_BEHAVIOUR.get(cmd.behaviour, "other") if cmd is not None else "track"
    if not running:
        behaviour = "hold"
    gamma = int(cmd.gamma) if cmd is not None else 0
    solve_s = min(float(command.solve_s), STATUS_SOLVE_MAX_S) if command is not None else 0.0
    solver_ok = bool(cmd.solver_ok) if cmd is not None else True
    return gamma, behaviour, solve_s, solver_ok


class CommandSender:
    """Builds and sends the gateway's frames of one cycle.

    Args:
        codec: hil_gateway.can.codec.Codec.
        can_cfg: the [can] configuration (which bus carries what).
        master: the CiA 402 master (controlword per node, drive states).
        buses: where the frames go (BusSet).
        geoms: the four legs' geometries.
        track_nominal_m: nominal track width d0, m.

    Attributes:
        cyl_target_m: (4, 6) cylinder targets, m (None until known: planned or held).
        errors: ``leg_ik`` (unreachable pose, previous targets kept) and ``encode`` (frame refused) counts.
    """

    def __init__(
        self,
        codec: Any,
        can_cfg: Any,
        master: Cia402Master,
        buses: BusSet,
        geoms: list[LegGeometry],
        track_nominal_m: float,
    ) -> None:
        self.codec = codec
        self.can_cfg = can_cfg
        self.master = master
        self.buses = buses
        self.geoms = geoms
        self._ik = LegsIkSolver(geoms)
        self.d0 = float(track_nominal_m)
        self.cyl_target_m: np.ndarray | None = None
        self.errors: Counter = Counter()

    # ---- cylinder targets -------------------------------------------------------------------------
    def cylinder_targets(self, cmd: ControlCommand, cyl_pos_m: np.ndarray) -> np.ndarray:
        """(4, 6) cylinder elongations, m: leg_ik of lateral (d - d0)/2, body raise, steering delta_i.

        A leg whose pose is unreachable keeps its previous targets (or its measured positions)."""
        lateral = 0.5 * (float(cmd.track_m) - self.d0)
        height = float(cmd.body_raise_m)
        poses = [LegPose(lateral_m=lateral, height_m=height, yaw_rad=float(d)) for d in cmd.steering_rad[:4]]
        out = np.empty((4, 6))
        try:
            elong = self._ik.elongations(poses)
        except Exception:  # noqa: BLE001 - a malformed command: every leg holds, as below
            elong = np.full((4, 6), np.nan)
        for i, geom in enumerate(self.geoms):
            if np.all(np.isfinite(elong[i])):
                out[i] = clip_to_stroke(elong[i], geom)
            else:  # unreachable pose: hold the previous targets for this leg
                self.errors["leg_ik"] += 1
                prev = self.cyl_target_m
                out[i] = prev[i] if prev is not None else cyl_pos_m[i]
        return out

    def plan(self, cmd: ControlCommand, cyl_pos_m: np.ndarray) -> None:
        """The controller stepped: its leg plan becomes the cylinder targets."""
        self.cyl_target_m = self.cylinder_targets(cmd, cyl_pos_m)

    def hold_if_unplanned(self, cyl_pos_m: np.ndarray) -> None:
        """Until the controller plans: hold the cylinders where they are (once all positions are known)."""
        if self.cyl_target_m is None and np.all(np.isfinite(cyl_pos_m)):
            self.cyl_target_m = cyl_pos_m.copy()

    # ---- frames -----------------------------------------------------------------------------------
    def send_sync(self, now_s: float) -> None:
        """NMT 'start' (broadcast, rate-limited by the master) while nodes are not operational, then SYNC
        on each bus that carries one."""
        buses = self.can_cfg.sync_buses()
        if self.master.nmt_start_due(now_s):
            for b in buses:
                self.buses.send(b, self.codec.encode_nmt("start", 0))
        for b in buses:
            self.buses.send(b, self.codec.encode_sync())

    def send(
        self, torque_nm: np.ndarray, status_mode: str, status_fields: tuple[int, str, float, bool]
    ) -> None:
        """Drive RPDOs, cylinder RPDOs (once targets are known), then the GATEWAY_STATUS frame; the frames
        of each bus go out in one ``send`` (one system call on SocketCAN, hil_gateway.can.batch_io)."""
        codec, cc, master = self.codec, self.can_cfg, self.master
        out: dict[str, list[can.Message]] = {}
        for w in range(1, 5):
            dev = f"drive{w}"
            cw = master.controlword(dev)
            enabled = master.nodes[dev].state.value == "operation_enabled"
            torque = float(torque_nm[w - 1]) if enabled else 0.0
            self._add(out, cc.drives.bus, codec.encode_drive_command, codec.drive_node(w), cw, torque)
        targets = self.cyl_target_m
        for leg in range(1, 5):
            for c in range(1, 7):
                cw = master.controlword(f"leg{leg}.cyl{c}")
                if targets is not None:  # positions unknown yet: only advance the state machines
                    pos = float(targets[leg - 1, c - 1])
                    node = codec.cylinder_node(leg, c)
                    self._add(out, cc.cylinders.bus, codec.encode_cylinder_command, node, cw, pos)
        self._add(out, cc.gateway.bus, codec.encode_gateway_status, status_mode, *status_fields)
        for bus, frames in out.items():
            self.buses.send(bus, frames)

    def _add(
        self, out: dict[str, list[can.Message]], bus: str, encode: Callable[..., can.Message], *args: Any
    ) -> None:
        try:
            out.setdefault(bus, []).append(encode(*args))
        except ValueError:  # encoder refused (out of range): counted, nothing sent
            self.errors["encode"] += 1
