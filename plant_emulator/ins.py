"""Emulated NovAtel SPAN GNSS/INS: turns the plant's pose into the solutions the receiver would output.

Three outputs, each at its own rate (plant time): INSPVACMP (50 Hz default), NMEA 2000 PGN 129025
position rapid update and PGN 129026 COG & SOG rapid update (10 Hz each by default). Latitude / longitude
come from the plant's local east-north-up position around a configurable origin (default: the paper's test
site 39.970 N, 116.316 E, section 4.3, whose E/N labels the paper swaps). Optional errors on position,
velocity, roll / pitch and heading, each a first-order Gauss-Markov process (:class:`GaussMarkov`: an RMS
and a correlation time; correlation time 0 = white noise, a new draw per solution), and a fixed latency:
a solution measured at t is emitted at t + latency and carries the GNSS time of t (``gps_seconds``, the
INSPVACMP MessageTime field), as SPAN stamps a solution with its time of validity. The azimuth rate is
exact (the SPAN-CPT's KVH fibre-optic gyro: 0.0667 deg/sqrt(h) angular random walk, 1 deg/h in-run bias;
negligible here). Values are SI (m, m/s, rad, rad/s) except latitude / longitude in degrees; the CAN codec
scales them.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np

from hil_gateway.tomlconf import Checks
from hil_gateway.world.geodesy import EnuOrigin, enu_to_geodetic

# NovAtel OEM7 enumerations (OEM7 Commands and Logs Reference Manual, "INS status", "position type")
INS_STATUS_SOLUTION_GOOD = 3
POS_TYPE_INS_RTKFIXED = 56

# GPS seconds (since 1980-01-06) at plant time 0 for lockstep runs: 2021-06-01 00:00:00 GPS time
DEFAULT_GPS_EPOCH_S = 1306540800.0
SECONDS_PER_WEEK = 604800.0


@dataclass(frozen=True)
class InsErrors:
    """SPAN INS output errors. RMS values per axis; each error is a first-order Gauss-Markov process
    with that RMS and correlation time (0: white, a new draw per solution). SI units.

    Attributes:
        latency_s: measurement to output, s (the GNSS time field keeps the measurement time).
        position_rms_m, position_correlation_s: east, north, up position error.
        velocity_rms_mps, velocity_correlation_s: east, north, up velocity error.
        roll_pitch_rms_rad, roll_pitch_correlation_s: roll and pitch error.
        heading_rms_rad, heading_correlation_s: azimuth (heading) error.
    """

    latency_s: float = 0.0
    position_rms_m: float = 0.0
    position_correlation_s: float = 0.0
    velocity_rms_mps: float = 0.0
    velocity_correlation_s: float = 0.0
    roll_pitch_rms_rad: float = 0.0
    roll_pitch_correlation_s: float = 0.0
    heading_rms_rad: float = 0.0
    heading_correlation_s: float = 0.0

    def __post_init__(self) -> None:
        c = Checks("ins")
        for f in fields(self):
            c.check_number(f.name, getattr(self, f.name), ge=0.0)


@dataclass(frozen=True)
class InsConfig:
    """Configuration of the emulated SPAN receiver.

    Attributes:
        origin: WGS84 origin of the world frame (X east, Y north), deg, deg, m.
        inspvacmp_rate_hz, position_rapid_rate_hz, cog_sog_rate_hz: output rates, Hz (0 disables one).
        errors: latency and Gauss-Markov errors (:class:`InsErrors`; default: none, an exact receiver).
        seed: seed of the noise generator (runs are reproducible).
        gps_epoch_s: GPS time at plant time 0, s since the GPS epoch.
        ins_status, position_type: the enumerations the receiver reports (solution good, INS RTK fixed).
    """

    origin: EnuOrigin = field(default_factory=lambda: EnuOrigin(39.970, 116.316, 50.0))
    inspvacmp_rate_hz: float = 50.0
    position_rapid_rate_hz: float = 10.0
    cog_sog_rate_hz: float = 10.0
    errors: InsErrors = field(default_factory=InsErrors)
    seed: int = 0
    gps_epoch_s: float = DEFAULT_GPS_EPOCH_S
    ins_status: int = INS_STATUS_SOLUTION_GOOD
    position_type: int = POS_TYPE_INS_RTKFIXED

    def __post_init__(self) -> None:
        c = Checks("ins")
        for name in ("inspvacmp_rate_hz", "position_rapid_rate_hz", "cog_sog_rate_hz"):
            c.check_number(name, getattr(self, name), ge=0.0, note="Hz")


@dataclass(frozen=True)
class InsSolution:
    """One INS solution as SPAN reports it (INSPVA content).

    Attributes:
        stamp_s: plant time of the measurement, s.
        gps_week, gps_seconds: GPS week number and seconds of week of the measurement.
        lat_deg, lon_deg, height_m: WGS84 position, deg, deg, m (ellipsoidal).
        north_mps, east_mps, up_mps: velocity in the local level frame, m/s.
        roll_rad, pitch_rad: attitude, rad (pitch positive nose up).
        azimuth_rad: heading clockwise from north, [0, 2 pi), rad.
        azimuth_rate_rad_s: d azimuth / dt, rad/s (= -r, r the counter-clockwise yaw rate).
        ins_status, position_type: NovAtel enumerations.
    """

    stamp_s: float
    gps_week: int
    gps_seconds: float
    lat_deg: float
    lon_deg: float
    height_m: float
    north_mps: float
    east_mps: float
    up_mps: float
    roll_rad: float
    pitch_rad: float
    azimuth_rad: float
    azimuth_rate_rad_s: float
    ins_status: int
    position_type: int

    def inspvacmp_fields(self) -> dict[str, float | int]:
        """Keyword arguments of ``Codec.encode_ins_pva`` for this solution (MessageTime = the GNSS time
        of the measurement, not of the sending)."""
        return {
            "gps_week_time_s": self.gps_seconds,
            "ins_status": self.ins_status,
            "position_type": self.position_type,
            "latitude_deg": self.lat_deg,
            "longitude_deg": self.lon_deg,
            "height_m": self.height_m,
            "vel_north_mps": self.north_mps,
            "vel_east_mps": self.east_mps,
            "vel_up_mps": self.up_mps,
            "roll_rad": self.roll_rad,
            "pitch_rad": self.pitch_rad,
            "azimuth_rad": self.azimuth_rad,
            "azimuth_rate_radps": self.azimuth_rate_rad_s,
        }

    @property
    def sog_mps(self) -> float:
        """Speed over ground, m/s (PGN 129026)."""
        return math.hypot(self.north_mps, self.east_mps)

    @property
    def cog_rad(self) -> float:
        """Course over ground clockwise from true north, [0, 2 pi), rad (PGN 129026)."""
        return math.atan2(self.east_mps, self.north_mps) % (2.0 * math.pi)


OUTPUTS: tuple[str, ...] = ("inspvacmp", "position_rapid", "cog_sog")


@dataclass
class GaussMarkov:
    """``n`` independent first-order Gauss-Markov errors with RMS ``rms`` and correlation time ``tau_s``.

    e(t + dt) = a e(t) + rms sqrt(1 - a^2) w, a = exp(-dt / tau), w ~ N(0, 1): stationary, so every
    sample has standard deviation ``rms`` and neighbours correlate as exp(-dt / tau). The first sample is
    drawn from the stationary distribution. ``tau_s`` = 0: white noise (a = 0, a new draw each sample).
    ``rms`` = 0: zero, and no random numbers are drawn.
    """

    n: int
    rms: float
    tau_s: float
    value: np.ndarray | None = None
    _t_s: float | None = None

    def sample(self, t_s: float, rng: np.random.Generator) -> np.ndarray:
        """The errors at time ``t_s`` (non-decreasing from call to call), shape (n,)."""
        if self.rms <= 0.0:
            return np.zeros(self.n)
        w = rng.standard_normal(self.n)
        if self.value is None or self.tau_s <= 0.0:
            self.value = self.rms * w
        else:
            dt = max(0.0, t_s - (self._t_s if self._t_s is not None else t_s))
            a = math.exp(-dt / self.tau_s)
            self.value = a * self.value + self.rms * math.sqrt(max(0.0, 1.0 - a * a)) * w
        self._t_s = t_s
        return self.value.copy()


@dataclass
class InsModel:
    """Schedules and produces the receiver's outputs from plant states.

    Call :meth:`measure` with the plant state whenever the plant time advances; it returns the outputs due
    now as (name, solution) pairs, name in :data:`OUTPUTS`.
    """

    config: InsConfig = field(default_factory=InsConfig)
    skipped_s: float = 0.0
    """Wall time the plant did not simulate, s (:meth:`skip`): GNSS time is plant time plus this."""
    _next_due_s: dict[str, float] = field(default_factory=dict)
    _queue: deque = field(default_factory=deque)
    _wake_s: float = 0.0  # nothing is due before this plant time, s (see measure)
    _rng: np.random.Generator = field(init=False)
    _errors: dict[str, GaussMarkov] = field(init=False)

    def __post_init__(self) -> None:
        c = self.config
        e = c.errors
        self._rng = np.random.default_rng(c.seed)
        # drawn in this order per solution (white: the same numbers as the white-noise model before)
        self._errors = {
            "position": GaussMarkov(3, e.position_rms_m, e.position_correlation_s),
            "velocity": GaussMarkov(3, e.velocity_rms_mps, e.velocity_correlation_s),
            "roll_pitch": GaussMarkov(2, e.roll_pitch_rms_rad, e.roll_pitch_correlation_s),
            "heading": GaussMarkov(1, e.heading_rms_rad, e.heading_correlation_s),
        }
        # first output one period after start, then on the grid k / rate
        self._next_due_s = {n: (1.0 / self._rate(n) if self._rate(n) > 0 else math.inf) for n in OUTPUTS}
        self._wake_s = min(self._next_due_s.values())

    def skip(self, seconds: float) -> None:
        """The plant did not simulate ``seconds`` of wall time (a real-time plant that fell behind skips
        it, ``Emulator``): GNSS time runs on with the wall clock, so the world reads as standing still for
        that time. A receiver's clock never steps back against the host's; a GNSS time that stayed on plant
        time would (the gateway would place every later solution ``seconds`` too early, issue 10 probe)."""
        if seconds > 0.0:
            self.skipped_s += seconds

    def _rate(self, name: str) -> float:
        c = self.config
        return {"inspvacmp": c.inspvacmp_rate_hz, "position_rapid": c.position_rapid_rate_hz}.get(
            name, c.cog_sog_rate_hz
        )

    def solution(
        self, t_s: float, state: np.ndarray, grade_rad: float = 0.0, up_m: float = 0.0
    ) -> InsSolution:
        """The solution for plant state ``state`` = (X, Y, psi, vx, vy, r, ...) at plant time ``t_s``.

        ``grade_rad`` (road grade under the robot, positive uphill) becomes the pitch; ``up_m`` the height
        above the origin. The errors (``InsConfig``) are added here; each call advances them to ``t_s``.
        """
        c = self.config
        x, y, psi, vx, vy, r = (float(v) for v in state[:6])
        east = vx * math.cos(psi) - vy * math.sin(psi)
        north = vx * math.sin(psi) + vy * math.cos(psi)
        up = 0.0
        roll = 0.0
        pitch = grade_rad
        err = {name: gm.sample(t_s, self._rng) for name, gm in self._errors.items()}
        rms = c.errors
        if rms.position_rms_m > 0:
            x, y, up_m = (float(v + e) for v, e in zip((x, y, up_m), err["position"], strict=True))
        if rms.velocity_rms_mps > 0:
            east, north, up = (float(v + e) for v, e in zip((east, north, up), err["velocity"], strict=True))
        if rms.roll_pitch_rms_rad > 0:
            roll, pitch = (float(v + e) for v, e in zip((roll, pitch), err["roll_pitch"], strict=True))
        if rms.heading_rms_rad > 0:
            psi += float(err["heading"][0])
        lat, lon, h = enu_to_geodetic(x, y, up_m, c.origin)
        gps = c.gps_epoch_s + t_s + self.skipped_s
        week = int(gps // SECONDS_PER_WEEK)
        return InsSolution(
            stamp_s=t_s,
            gps_week=week,
            gps_seconds=gps - week * SECONDS_PER_WEEK,
            lat_deg=float(lat),
            lon_deg=float(lon),
            height_m=float(h),
            north_mps=north,
            east_mps=east,
            up_mps=up,
            roll_rad=roll,
            pitch_rad=pitch,
            azimuth_rad=(math.pi / 2.0 - psi) % (2.0 * math.pi),
            azimuth_rate_rad_s=-r,
            ins_status=c.ins_status,
            position_type=c.position_type,
        )

    def measure(
        self, t_s: float, state: np.ndarray, grade_rad: float = 0.0, up_m: float = 0.0
    ) -> list[tuple[str, InsSolution]]:
        """Outputs due at plant time ``t_s`` (after the configured latency), oldest first.

        Called every plant step (1 kHz) but due at the output rates: before the next due output or queued
        solution it returns at once (one comparison)."""
        if t_s + 1e-9 < self._wake_s:
            return []
        due = [n for n in OUTPUTS if self._rate(n) > 0 and t_s + 1e-9 >= self._next_due_s[n]]
        if due:
            sol = self.solution(t_s, state, grade_rad, up_m)
            for n in due:
                period = 1.0 / self._rate(n)
                # keep the output grid fixed (no drift) but never emit twice for one instant
                self._next_due_s[n] = max(self._next_due_s[n] + period, t_s + 0.5 * period)
                self._queue.append((t_s + self.config.errors.latency_s, n, sol))
        out: list[tuple[str, InsSolution]] = []
        while self._queue and self._queue[0][0] <= t_s + 1e-9:
            _, n, sol = self._queue.popleft()
            out.append((n, sol))
        self._wake_s = min(min(self._next_due_s.values()), self._queue[0][0] if self._queue else math.inf)
        return out
