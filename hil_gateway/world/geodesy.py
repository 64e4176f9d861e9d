"""WGS84 geodetic coordinates <-> local east-north-up (ENU) around an origin.

Pure functions on floats / numpy arrays, no state. The world frame of the project (X east, Y north,
docs/architecture.md) is the ENU frame of the scenario's origin; heights are ellipsoidal (WGS84), m.
Geodetic -> ECEF is the closed form; ECEF -> geodetic uses Bowring's method with two iterations
(error well below 1 mm for heights within +-10 km of the ellipsoid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WGS84_A_M = 6378137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)  # semi-minor axis, m
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared


def geodetic_to_ecef(lat_deg, lon_deg, height_m):
    """WGS84 latitude, longitude (deg) and ellipsoidal height (m) -> ECEF x, y, z (m)."""
    lat = np.radians(lat_deg)
    lon = np.radians(lon_deg)
    sin_lat = np.sin(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
    x = (n + height_m) * np.cos(lat) * np.cos(lon)
    y = (n + height_m) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + height_m) * sin_lat
    return x, y, z


def ecef_to_geodetic(x_m, y_m, z_m):
    """ECEF x, y, z (m) -> WGS84 latitude, longitude (deg), ellipsoidal height (m) (Bowring, 2 iterations)."""
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    z = np.asarray(z_m, dtype=float)
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    beta = np.arctan2(z * WGS84_A_M, p * WGS84_B_M)  # reduced latitude, first guess
    lat = beta
    for _ in range(2):
        lat = np.arctan2(
            z + WGS84_EP2 * WGS84_B_M * np.sin(beta) ** 3,
            p - WGS84_E2 * WGS84_A_M * np.cos(beta) ** 3,
        )
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
    sin_lat = np.sin(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
    cos_lat = np.cos(lat)
    # height: use the better-conditioned formula away from the poles
    height = np.where(
        np.abs(cos_lat) > 1e-6,
        p / np.where(np.abs(cos_lat) > 1e-6, cos_lat, 1.0) - n,
        np.abs(z) - WGS84_B_M,
    )
    return np.degrees(lat), np.degrees(lon), height


@dataclass(frozen=True)
class EnuOrigin:
    """Origin of a local east-north-up frame: WGS84 latitude, longitude (deg), ellipsoidal height (m)."""

    lat_deg: float
    lon_deg: float
    height_m: float = 0.0

    def __post_init__(self) -> None:
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError(f"origin latitude must be in [-90, 90] deg, got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 360.0:
            raise ValueError(f"origin longitude must be in [-180, 360] deg, got {self.lon_deg}")
        if not all(math.isfinite(v) for v in (self.lat_deg, self.lon_deg, self.height_m)):
            raise ValueError("origin must be finite")

    def _rotation(self) -> np.ndarray:
        """Rows: unit vectors east, north, up in ECEF."""
        lat = math.radians(self.lat_deg)
        lon = math.radians(self.lon_deg)
        sl, cl = math.sin(lat), math.cos(lat)
        so, co = math.sin(lon), math.cos(lon)
        return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])


def geodetic_to_enu(lat_deg, lon_deg, height_m, origin: EnuOrigin):
    """WGS84 (deg, deg, m) -> east, north, up (m) in the tangent frame at ``origin``."""
    x, y, z = geodetic_to_ecef(lat_deg, lon_deg, height_m)
    x0, y0, z0 = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.height_m)
    d = np.stack([np.asarray(x) - x0, np.asarray(y) - y0, np.asarray(z) - z0])
    e, n, u = np.tensordot(origin._rotation(), d, axes=1)
    return _scalar(e), _scalar(n), _scalar(u)


def enu_to_geodetic(east_m, north_m, up_m, origin: EnuOrigin):
    """East, north, up (m) in the tangent frame at ``origin`` -> WGS84 lat, lon (deg), height (m)."""
    enu = np.stack([np.asarray(east_m, float), np.asarray(north_m, float), np.asarray(up_m, float)])
    d = np.tensordot(origin._rotation().T, enu, axes=1)
    x0, y0, z0 = geodetic_to_ecef(origin.lat_deg, origin.lon_deg, origin.height_m)
    lat, lon, h = ecef_to_geodetic(d[0] + x0, d[1] + y0, d[2] + z0)
    return _scalar(lat), _scalar(lon), _scalar(h)


def yaw_to_azimuth_deg(yaw_rad: float) -> float:
    """Project yaw (rad, counter-clockwise from east) -> navigation azimuth (deg, clockwise from north,
    in [0, 360))."""
    return (90.0 - math.degrees(yaw_rad)) % 360.0


def azimuth_deg_to_yaw(azimuth_deg: float) -> float:
    """Navigation azimuth (deg, clockwise from north) -> yaw (rad, counter-clockwise from east, [-pi, pi])."""
    yaw = math.radians(90.0 - azimuth_deg)
    return math.atan2(math.sin(yaw), math.cos(yaw))


def _scalar(v):
    a = np.asarray(v)
    return float(a) if a.ndim == 0 else a
