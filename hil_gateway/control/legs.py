"""From a control command to the 24 cylinder targets: Stewart inverse kinematics per leg.

Leg i carries wheel i (W1 FL, W2 RL, W3 FR, W4 RR). Its pose: lateral offset (d - d0)/2 outwards (the
planned track), height = planned body raise, yaw = steering angle delta_i (eqs 1-2).
"""

from __future__ import annotations

import numpy as np

from hil_gateway.control.types import ControlCommand
from hil_gateway.model.params import RobotParams
from hil_gateway.model.stewart import LegGeometry, LegKinematicsError, LegPose, LegsIkSolver, leg_geometries


class LegTargets:
    """Cylinder elongation targets (4, 6), m, for the track, body raise and steering of a command."""

    def __init__(self, params: RobotParams):
        self.params = params
        self.geoms: tuple[LegGeometry, ...] = leg_geometries(params)
        self._ik = LegsIkSolver(self.geoms)

    def poses(self, cmd: ControlCommand) -> list[LegPose]:
        """The four leg poses the command asks for."""
        half = 0.5 * (cmd.track_m - self.params.track_nominal_m)
        return [
            LegPose(lateral_m=half, height_m=cmd.body_raise_m, yaw_rad=float(cmd.steering_rad[i]))
            for i in range(4)
        ]

    def elongations(self, cmd: ControlCommand) -> np.ndarray:
        """(4, 6) cylinder elongations, m (relative to the nominal-pose lengths): ``leg_ik`` of each leg;
        LegKinematicsError on a non-finite pose."""
        out = self._ik.elongations(self.poses(cmd)).copy()
        if not np.all(np.isfinite(out)):
            raise LegKinematicsError(f"non-finite leg pose in {self.poses(cmd)}")
        return out
