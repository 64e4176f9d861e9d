"""The gateway's feedback path without a bus, for ``hil-gateway sim`` (``[sim] io = "emulated"``).

The plant's sensor outputs (``plant_emulator.devices.PlantDevices``: INS solutions, drive TPDO values,
cylinder positions) are encoded to CAN frames and decoded again by the CAN codec, so they carry exactly
the bus's resolution, and are then handed to the gateway's estimator (``service.feedback``) with the calls
the gateway makes (``Feedback.apply`` for ``ins_pva`` / ``drive_motion`` / ``cylinder_status``,
``update_leg_poses``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import Any

import can
import numpy as np

from hil_gateway.can.codec import Codec
from hil_gateway.can.config import CanConfig
from hil_gateway.estimation.gnss_clock import GnssClock
from hil_gateway.model.params import RobotParams
from hil_gateway.model.stewart import LegFkSolver, LegPose, leg_geometries
from hil_gateway.service.feedback import ins_sample

# statusword of an enabled cylinder (CiA 402 OPERATION ENABLED + voltage enabled + remote); the sim does
# not read it, the codec needs one
_STATUS_ENABLED = 0x0237


class CanFeedback:
    """Feeds ``estimator`` as the gateway does, through the codec's encoding (see the module docstring).

    Frames the codec cannot encode or decode are counted in ``errors`` (by reason) and skipped.
    """

    def __init__(
        self, estimator: Any, can_cfg: CanConfig, params: RobotParams, gnss_clock: GnssClock | None = None
    ) -> None:
        self.estimator = estimator
        self.gnss_clock = gnss_clock
        self.cfg = can_cfg
        self.codec = Codec(can_cfg)
        self.geoms = leg_geometries(params)
        self._fk = [LegFkSolver(g) for g in self.geoms]
        self.leg_poses: list[LegPose | None] = [None] * 4
        self.errors: Counter = Counter()
        self._cyl_raw: np.ndarray | None = None
        self.cyl_pos_m = np.full((4, 6), np.nan)

    def ins(self, solution: Any, now_s: float) -> None:
        """An INSPVACMP with ``solution`` (``plant_emulator.ins.InsSolution``) read at ``now_s``."""
        try:
            frames = self.codec.encode_ins_pva(**solution.inspvacmp_fields())
        except ValueError:
            self.errors["encode:ins_pva"] += 1
            return
        dec = None
        for frame in frames:
            dec = self.codec.decode(frame, self.cfg.ins.bus) or dec
        if dec is None or dec.kind != "ins_pva":
            self.errors["decode:ins_pva"] += 1
            return
        self.estimator.on_ins(ins_sample(dec.signals, now_s, self.gnss_clock))  # as Feedback.apply

    def _through_codec(self, kind: str, bus: str, encode: Callable[..., can.Message], *args: Any) -> Any:
        """A frame of ``kind`` encoded from ``args`` and decoded back as the gateway would; None (counted
        per reason) when the encoder refuses the values or the frame does not decode to ``kind``."""
        try:
            msg = encode(*args)
        except ValueError:
            self.errors[f"encode:{kind}"] += 1
            return None
        dec = self.codec.decode(msg, bus)
        if dec is None or dec.kind != kind:
            self.errors[f"decode:{kind}"] += 1
            return None
        return dec

    def wheels(self, tpdos: list[Any]) -> None:
        """The drives' TPDO2 values (``plant_emulator.drive.DriveTpdo``, W1..W4)."""
        codec = self.codec
        for i, tp in enumerate(tpdos):
            args = (codec.drive_node(i + 1), tp.wheel_speed_rad_s, tp.wheel_angle_rad)
            dec = self._through_codec("drive_motion", self.cfg.drives.bus, codec.encode_drive_motion, *args)
            if dec is None:
                continue
            self.estimator.on_wheel_speed(dec.index[0] - 1, float(dec.signals["wheel_speed_radps"]))

    def cylinders(self, positions_m: np.ndarray) -> None:
        """The 24 cylinder positions (4, 6), m: through TPDO1 encoding, then the legs' forward kinematics
        (as ``Gateway.update_leg_poses``); only when a position changed."""
        pos = np.asarray(positions_m, float)
        if self._cyl_raw is not None and np.array_equal(pos, self._cyl_raw):
            return
        self._cyl_raw = pos.copy()
        for li in range(4):
            for ci in range(6):
                args = (self.codec.cylinder_node(li + 1, ci + 1), _STATUS_ENABLED, float(pos[li, ci]))
                encode = self.codec.encode_cylinder_status
                dec = self._through_codec("cylinder_status", self.cfg.cylinders.bus, encode, *args)
                if dec is None:
                    continue
                leg, cyl = dec.index
                self.cyl_pos_m[leg - 1, cyl - 1] = float(dec.signals["position_m"])
        for i, fk in enumerate(self._fk):
            if np.all(np.isfinite(self.cyl_pos_m[i])):
                try:
                    self.leg_poses[i] = fk.solve(self.cyl_pos_m[i], guess=self.leg_poses[i])
                except Exception:  # noqa: BLE001 - as the gateway: FK not converging must not stop the loop
                    self.errors["leg_fk"] += 1
        if all(p is not None for p in self.leg_poses):
            ps = [p for p in self.leg_poses if p is not None]
            self.estimator.on_leg_poses(
                [p.lateral_m for p in ps], [p.height_m for p in ps], [p.yaw_rad for p in ps]
            )
