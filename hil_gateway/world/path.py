"""Reference paths: a chain of straight, arc and lane-change segments sampled on a uniform arc length.

The path gives the geometric part of the reference x* = [Px*, Py*, Ptheta*] (paper, section 2.1); the
time law (:mod:`hil_gateway.world.speed`) turns it into x*(t). Curvature is signed (left turn
positive, 1/m); eq 2 of the paper gives its magnitude K and the turning direction C_d.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

SAMPLE_M = 0.01
"""Arc-length spacing of the stored samples, m."""


@dataclass(frozen=True)
class Segment:
    """One piece of a path.

    Attributes:
        type: "straight" (length_m), "arc" (radius_m, angle_deg, left positive) or "lane_change"
            (length_m along the entry direction, offset_m sideways, left positive; quintic profile
            with zero curvature at both ends).
        free_width_left_m, free_width_right_m: free (drivable, empty) space beside the path on this
            segment, from the path's centre line to its edge on that side, m; None (default): not known,
            the robot must stay on its path (no detour to that side).
    """

    type: str
    length_m: float = 0.0
    radius_m: float = 0.0
    angle_deg: float = 0.0
    offset_m: float = 0.0
    free_width_left_m: float | None = None
    free_width_right_m: float | None = None

    def validate(self) -> None:
        """Raise ValueError for an unknown type or a non-physical dimension."""
        if self.type == "straight":
            if not self.length_m > 0.0:
                raise ValueError(f"straight segment needs length_m > 0, got {self.length_m}")
        elif self.type == "arc":
            if not self.radius_m > 0.0 or self.angle_deg == 0.0:
                raise ValueError(f"arc segment needs radius_m > 0 and angle_deg != 0, got {self}")
        elif self.type == "lane_change":
            if not self.length_m > 0.0:
                raise ValueError(f"lane_change segment needs length_m > 0, got {self.length_m}")
        else:
            raise ValueError(f"unknown segment type {self.type!r} (straight | arc | lane_change)")
        for w in (self.free_width_left_m, self.free_width_right_m):
            if w is not None and not w >= 0.0:
                raise ValueError(f"free widths must be >= 0 m, got {w}")


def _segment_samples(seg: Segment) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Local samples of one segment starting at the origin heading +x: (s_m, x_m, y_m, kappa_1pm)."""
    if seg.type == "straight":
        n = max(2, int(np.ceil(seg.length_m / SAMPLE_M)) + 1)
        s = np.linspace(0.0, seg.length_m, n)
        return s, s.copy(), np.zeros(n), np.zeros(n)
    if seg.type == "arc":
        angle = np.deg2rad(seg.angle_deg)
        length = seg.radius_m * abs(angle)
        n = max(2, int(np.ceil(length / SAMPLE_M)) + 1)
        s = np.linspace(0.0, length, n)
        kappa = np.sign(angle) / seg.radius_m
        th = kappa * s
        x = np.sin(th) / kappa
        y = (1.0 - np.cos(th)) / kappa
        return s, x, y, np.full(n, kappa)
    # lane change: y(xi) = h (10 xi^3 - 15 xi^4 + 6 xi^5), xi = x / L
    n = max(200, int(np.ceil(seg.length_m / SAMPLE_M * 4)))
    xi = np.linspace(0.0, 1.0, n)
    L, h = seg.length_m, seg.offset_m
    x = L * xi
    y = h * (10 * xi**3 - 15 * xi**4 + 6 * xi**5)
    dy = h * (30 * xi**2 - 60 * xi**3 + 30 * xi**4) / L
    ddy = h * (60 * xi - 180 * xi**2 + 120 * xi**3) / L**2
    kappa = ddy / (1.0 + dy**2) ** 1.5
    ds = np.sqrt(np.diff(x) ** 2 + np.diff(y) ** 2)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    return s, x, y, kappa


class Path:
    """A planar reference path in the world frame (X east, Y north), sampled every SAMPLE_M metres."""

    def __init__(
        self, segments: Sequence[Segment], x0_m: float = 0.0, y0_m: float = 0.0, heading0_rad: float = 0.0
    ):
        if not segments:
            raise ValueError("a path needs at least one segment")
        s_all, x_all, y_all, k_all = [np.array([0.0])], [np.array([x0_m])], [np.array([y0_m])], []
        psi_end, s_end, px, py = heading0_rad, 0.0, x0_m, y0_m
        k_first = None
        self._free: list[tuple[float, float, float | None, float | None]] = []
        for seg in segments:
            seg.validate()
            s, x, y, k = _segment_samples(seg)
            c, sn = np.cos(psi_end), np.sin(psi_end)
            X = px + c * x - sn * y
            Y = py + sn * x + c * y
            s_all.append(s_end + s[1:])
            x_all.append(X[1:])
            y_all.append(Y[1:])
            k_all.append(k[1:])
            if k_first is None:
                k_first = k[0]
            # end heading of the segment
            if seg.type == "arc":
                psi_end += np.deg2rad(seg.angle_deg)
            elif seg.type == "lane_change":
                psi_end += 0.0
            self._free.append((s_end, s_end + s[-1], seg.free_width_left_m, seg.free_width_right_m))
            s_end += s[-1]
            px, py = X[-1], Y[-1]
        s_raw = np.concatenate(s_all)
        x_raw = np.concatenate(x_all)
        y_raw = np.concatenate(y_all)
        k_raw = np.concatenate([[k_first], *k_all])
        self.length_m = float(s_raw[-1])
        n = int(np.ceil(self.length_m / SAMPLE_M)) + 1
        self.s = np.linspace(0.0, self.length_m, n)
        self.x = np.interp(self.s, s_raw, x_raw)
        self.y = np.interp(self.s, s_raw, y_raw)
        self.kappa = np.interp(self.s, s_raw, k_raw)
        # heading = heading0 + integral of curvature (continuous, unwrapped)
        dpsi = np.concatenate([[0.0], np.cumsum(0.5 * (self.kappa[1:] + self.kappa[:-1]) * np.diff(self.s))])
        self.psi = heading0_rad + dpsi

    def _clip(self, s_m):
        return np.minimum(np.maximum(s_m, 0.0), self.length_m)  # np.clip without its dispatch cost

    def pose_at(self, s_m: float) -> tuple[float, float, float]:
        """(X m, Y m, psi rad) at arc length s_m; beyond the ends the path continues straight."""
        sc = float(self._clip(s_m))
        X = float(np.interp(sc, self.s, self.x))
        Y = float(np.interp(sc, self.s, self.y))
        psi = float(np.interp(sc, self.s, self.psi))
        extra = s_m - sc
        return X + extra * np.cos(psi), Y + extra * np.sin(psi), psi

    def poses_at(self, s_m: np.ndarray) -> np.ndarray:
        """Vectorised pose_at: (n, 3) array of [X m, Y m, psi rad]."""
        s_m = np.asarray(s_m, dtype=float)
        sc = self._clip(s_m)
        psi = np.interp(sc, self.s, self.psi)
        extra = s_m - sc
        X = np.interp(sc, self.s, self.x) + extra * np.cos(psi)
        Y = np.interp(sc, self.s, self.y) + extra * np.sin(psi)
        return np.stack([X, Y, psi], axis=-1)

    def curvature_at(self, s_m) -> np.ndarray:
        """Signed curvature, 1/m (left positive); zero beyond the ends."""
        s_m = np.asarray(s_m, dtype=float)
        k = np.interp(self._clip(s_m), self.s, self.kappa)
        return np.where((s_m < 0.0) | (s_m > self.length_m), 0.0, k)

    def free_width(self, s0_m: float, s1_m: float) -> tuple[float | None, float | None]:
        """Smallest free width (left, right) over the segments touching [s0_m, s1_m], m (None: unknown)."""
        out: list[float | None] = []
        for side in (2, 3):
            widths = [f[side] for f in self._free if f[0] <= s1_m and f[1] >= s0_m]
            out.append(None if not widths or any(w is None for w in widths) else float(min(widths)))
        return out[0], out[1]

    def project(
        self, X_m: float, Y_m: float, s_hint_m: float | None = None, window_m: float | None = None
    ) -> tuple[float, float]:
        """Closest point of the path: (s_m, lateral_m), lateral left of the path positive.

        With ``s_hint_m`` and ``window_m`` only the samples within +-window_m of s_hint_m are searched
        (a path that comes back near itself cannot make the projection jump).
        """
        lo, hi = 0, len(self.s)
        if s_hint_m is not None and window_m is not None and math.isfinite(s_hint_m):
            lo = min(max(int(np.searchsorted(self.s, s_hint_m - window_m)), 0), len(self.s) - 1)
            hi = min(max(int(np.searchsorted(self.s, s_hint_m + window_m)), lo + 1), len(self.s))
        d2 = (self.x[lo:hi] - X_m) ** 2 + (self.y[lo:hi] - Y_m) ** 2
        i = lo + int(np.argmin(d2))
        c, sn = np.cos(self.psi[i]), np.sin(self.psi[i])
        dx, dy = X_m - self.x[i], Y_m - self.y[i]
        along = c * dx + sn * dy
        lateral = -sn * dx + c * dy
        return float(self.s[i] + along), float(lateral)
