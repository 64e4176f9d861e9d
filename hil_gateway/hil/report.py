"""Run log of a closed-loop run, its metrics (metrics.json) and plots (PNG). Shared by ``sim`` and ``demo``.

RunLog holds per-cycle arrays (one row per control cycle, SI units):

======================  ========  ==============================================================
field                   shape     meaning
======================  ========  ==============================================================
t                       (n,)      cycle time, s
x                       (n, 10)   state at the cycle (X, Y, psi, vx, vy, r, w1..w4): the plant's true
                                  state where the run knows it, else the measured one
x_meas                  (n, 10)   the state the controller was given (measured / estimated)
x_std                   (n, 3)    the estimator's 1-sigma of x_meas's X m, Y m, yaw rad (nan: none)
x_ref                   (n, 3)    reference [X m, Y m, yaw rad]
error                   (n, 3)    e = x - x* [X m, Y m, yaw rad] (yaw wrapped), on ``x``
u                       (n, 4)    motor torque commands, N m
steering                (n, 4)    commanded steering angles delta_i, rad
track_m                 (n,)      planned track width d, m
track_actual_m          (n,)      track width the plant has (legs), m (nan if unknown)
body_raise_m            (n,)      planned body raise, m
gamma                   (n,)      Gamma(t) (eq 9)
behaviour               list[str] active behaviour alpha_i
solve_s                 (n,)      controller wall time of the cycle, s
solver_ok               (n,)      False where the shifted previous solution was used
n_eff                   (n,)      horizon steps after the cut (eq 13)
slip                    (n,)      plant's largest |lambda_i| so far (nan if unknown)
======================  ========  ==============================================================
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil_gateway.control.types import ControlCommand


@dataclass
class RunLog:
    """Per-cycle record of a run; append with ``add`` then ``finish``."""

    scenario: str = ""
    controller: str = ""
    solver: str = ""
    rows: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)
    wheel_radius_m: float | None = None  # for the rim speeds of wheels.png (None: wheel speeds in rad/s)

    def add(
        self,
        t_s: float,
        x: np.ndarray,
        cmd: ControlCommand,
        track_actual_m: float = float("nan"),
        slip: float = float("nan"),
        measured: np.ndarray | None = None,
        measured_std: np.ndarray | None = None,
    ) -> None:
        """Record one cycle. ``x``: the state the errors are measured on; ``measured``: the state the
        controller was given when it differs from ``x`` (the plant's true state): the errors are then
        x - x* (yaw wrapped), not the controller's own ``cmd.tracking_error``. ``measured_std``: the
        estimator's 1-sigma of ``measured``'s X (m), Y (m), yaw (rad), from its covariance."""
        x_ref = np.asarray(cmd.info.get("x_ref", np.full(3, np.nan)), float)
        if measured is None:
            error = np.asarray(cmd.tracking_error, float).copy()
            x_meas = np.asarray(x, float).copy()
        else:
            error = np.asarray(x, float)[:3] - x_ref
            error[2] = math.remainder(float(error[2]), 2.0 * math.pi)
            x_meas = np.asarray(measured, float).copy()
        self.rows.append(
            (
                t_s,
                np.asarray(x, float).copy(),
                x_ref,
                error,
                np.asarray(cmd.motor_torque_nm, float).copy(),
                np.asarray(cmd.steering_rad, float).copy(),
                cmd.track_m,
                track_actual_m,
                cmd.body_raise_m,
                cmd.gamma,
                cmd.behaviour,
                cmd.solve_s,
                cmd.solver_ok,
                int(cmd.info.get("n_eff", -1)),
                slip,
                x_meas,
                np.full(3, np.nan) if measured_std is None else np.asarray(measured_std, float).copy(),
            )
        )

    def arrays(self) -> dict:
        """The log as a dict of numpy arrays (see the module docstring)."""
        names = (
            "t x x_ref error u steering track_m track_actual_m body_raise_m gamma behaviour solve_s "
            "solver_ok n_eff slip x_meas x_std"
        ).split()
        if not self.rows:
            return {n: np.zeros(0) for n in names}
        cols = list(zip(*self.rows, strict=True))
        out = {}
        for n, c in zip(names, cols, strict=True):
            out[n] = list(c) if n == "behaviour" else np.array(c)
        return out


END_TOLERANCE_M = 0.2
"""A run is complete when the robot's true centre ends within this of the path's end (and overshot it by
no more than this), m."""
REST_SPEED_MPS = 0.05
"""... and its true speed is below this, m/s."""
SLIP_BOUND = 0.10
"""Bound of |lambda_i| (eq 8) for ``slip_over_bound_s``: 10 %, below the Burckhardt peak (17 % on dry
asphalt) with margin; the slip penalty of the MPC keeps normal driving far below it."""


def completion_metrics(
    t_s,
    s_m,
    speed_mps,
    slip,
    path_length_m: float,
    end_tolerance_m: float = END_TOLERANCE_M,
    rest_speed_mps: float = REST_SPEED_MPS,
    slip_bound: float = SLIP_BOUND,
) -> dict:
    """Honest end-of-run metrics from the plant's TRUE trajectory (shared by ``sim`` and ``demo``).

    Args:
        t_s, s_m, speed_mps, slip: per-cycle samples (n,): time, the true centre's arc length along the
            path (projection), its speed |v| and the largest |lambda_i| of the cycle (nan: unknown).
        path_length_m: length of the path.

    Returns: ``completed`` (ended within end_tolerance_m of the end, at rest below rest_speed_mps, and
    never more than end_tolerance_m past the end), ``overshoot_m`` (largest distance past the end, >= 0),
    ``final_distance_m`` (|end - final arc length|), ``final_speed_mps``, ``slip_over_bound_s`` (time with
    the cycle's max |slip| above ``slip_bound``) and ``slip_bound``.
    """
    t = np.asarray(t_s, dtype=float).reshape(-1)
    s = np.asarray(s_m, dtype=float).reshape(-1)
    v = np.asarray(speed_mps, dtype=float).reshape(-1)
    lam = np.asarray(slip, dtype=float).reshape(-1)
    out = {
        "completed": False,
        "overshoot_m": float("nan"),
        "final_distance_m": float("nan"),
        "final_speed_mps": float("nan"),
        "slip_over_bound_s": float("nan"),
        "slip_bound": float(slip_bound),
    }
    if len(t) == 0 or not (len(t) == len(s) == len(v) == len(lam)):
        return out
    overshoot = max(float(np.nanmax(s)) - path_length_m, 0.0) if np.any(np.isfinite(s)) else float("nan")
    final_d = abs(path_length_m - float(s[-1]))
    final_v = abs(float(v[-1]))
    dt = np.diff(t, append=t[-1] + (float(np.median(np.diff(t))) if len(t) > 1 else 0.0))
    over = np.isfinite(lam) & (lam > slip_bound)
    out.update(
        completed=bool(
            np.isfinite(final_d)
            and final_d <= end_tolerance_m
            and final_v < rest_speed_mps
            and overshoot <= end_tolerance_m
        ),
        overshoot_m=overshoot,
        final_distance_m=final_d,
        final_speed_mps=final_v,
        slip_over_bound_s=float(np.sum(dt[over])) if np.any(np.isfinite(lam)) else float("nan"),
    )
    return out


def compute_metrics(log: RunLog, scenario, completed: bool, dt_s: float = 0.02, **extra) -> dict:
    """The metrics.json content of a run.

    Keys: scenario, controller, solver, cycles, completed, max_abs_error_x_m, max_abs_error_y_m,
    max_abs_error_yaw_deg, rms_error_lateral_m, solve_ms_median, solve_ms_p99, solve_ms_max,
    fallbacks, gamma_active_s, behaviours (seconds per behaviour), and when Gamma was 1:
    peak_error_lateral_gamma1_m (signed, left +), max_abs_error_xy_gamma1_m; plus ``extra``
    (collisions, max_abs_slip, ...; ``completion_metrics`` gives the end-of-run keys). Errors are over
    the whole run. ``completed`` (given) wins over a "completed" in ``extra``.
    """
    a = log.arrays()
    n = len(a["t"])
    err = a["error"] if n else np.zeros((0, 3))
    solve_ms = a["solve_s"] * 1e3 if n else np.zeros(0)
    finite = np.all(np.isfinite(err), axis=1) if n else np.zeros(0, bool)
    e = err[finite]
    lateral = np.zeros(0)
    if n and len(e):
        psi_ref = a["x_ref"][finite, 2]
        lateral = -np.sin(psi_ref) * e[:, 0] + np.cos(psi_ref) * e[:, 1]
    behaviours: dict[str, float] = {}
    for b in a["behaviour"] if n else []:
        behaviours[b] = behaviours.get(b, 0.0) + dt_s

    def mx(v):
        return float(np.max(np.abs(v))) if len(v) else float("nan")

    def pct(v, q):
        return float(np.percentile(v, q)) if len(v) else float("nan")

    m = {
        "scenario": getattr(scenario, "name", str(scenario)),
        "controller": log.controller,
        "solver": log.solver,
        "cycles": int(n),
        "completed": bool(completed),
        "max_abs_error_x_m": mx(e[:, 0]) if len(e) else float("nan"),
        "max_abs_error_y_m": mx(e[:, 1]) if len(e) else float("nan"),
        "max_abs_error_yaw_deg": float(np.rad2deg(mx(e[:, 2]))) if len(e) else float("nan"),
        "max_abs_error_lateral_m": mx(lateral),
        "rms_error_lateral_m": float(np.sqrt(np.mean(lateral**2))) if len(lateral) else float("nan"),
        "solve_ms_median": pct(solve_ms, 50),
        "solve_ms_p99": pct(solve_ms, 99),
        "solve_ms_max": float(np.max(solve_ms)) if len(solve_ms) else float("nan"),
        "fallbacks": int(np.sum(~a["solver_ok"].astype(bool))) if n else 0,
        "gamma_active_s": float(np.sum(a["gamma"]) * dt_s) if n else 0.0,
        "behaviours_s": {k: round(v, 3) for k, v in behaviours.items()},
    }
    g1 = a["gamma"].astype(bool)[finite] if n else np.zeros(0, bool)
    if len(lateral) and np.any(g1):
        i = int(np.argmax(np.abs(lateral[g1])))
        m["peak_error_lateral_gamma1_m"] = float(lateral[g1][i])  # signed, left positive
        m["max_abs_error_xy_gamma1_m"] = float(np.max(np.abs(e[g1, :2])))
    m.update(extra)
    m["completed"] = bool(completed)
    return m


def write_log(log: RunLog, out_dir: Path) -> Path:
    """Write the per-cycle arrays to run_log.npz (numpy; behaviour as strings; the wheel radius, m, as a
    scalar ``wheel_radius_m`` when known) and return its path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    a = log.arrays()
    a["behaviour"] = np.array(a["behaviour"], dtype=str)
    if log.wheel_radius_m is not None:
        a["wheel_radius_m"] = np.array(float(log.wheel_radius_m))
    p = out_dir / "run_log.npz"
    np.savez_compressed(p, **a)
    return p


def write_metrics(metrics: dict, out_dir: Path) -> Path:
    """Write metrics.json (NaN as null) and return its path."""
    out_dir.mkdir(parents=True, exist_ok=True)

    def clean(v):
        if isinstance(v, float) and not np.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, np.generic):
            return clean(v.item())
        return v

    p = out_dir / "metrics.json"
    p.write_text(json.dumps(clean(metrics), indent=2, sort_keys=True) + "\n")
    return p


def write_plots(log: RunLog, out_dir: Path, title: str = "", scenario=None) -> list[Path]:
    """PNG plots, all on mission time: tracking.png (X, Y, yaw and their errors, like the paper's Figs 6-8,
    10), path.png (XY with the wheels' tracks at +-d/2, the scenario's obstacles if ``scenario`` is given;
    a lane change gets a stretched Y axis, said in the title), solve_time.png (per-cycle solve time with
    the period as budget line, and its distribution: Fig 9), wheels.png (per-wheel torque and rim speed,
    slip), estimate.png (estimate minus true X, Y, yaw with the covariance's +-2 sigma, when an estimator
    stood between plant and controller), gamma.png (Gamma(t), track, raise).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    a = log.arrays()
    t = a["t"]
    paths = []
    title = title or f"{log.scenario} ({log.controller}, {log.solver})"

    fig, ax = plt.subplots(3, 2, figsize=(12, 9), sharex=True)
    labels = [("X", "m", 1.0), ("Y", "m", 1.0), ("yaw", "deg", np.rad2deg(1.0))]
    for i, (name, unit, k) in enumerate(labels):
        ax[i, 0].plot(t, a["x_ref"][:, i] * k, "k--", label=f"{name}* (reference)")
        ax[i, 0].plot(t, a["x"][:, i] * k, "b", label=name)
        ax[i, 0].set_ylabel(f"{name} [{unit}]")
        ax[i, 0].legend(loc="best", fontsize=8)
        ax[i, 1].plot(t, a["error"][:, i] * k, "r")
        ax[i, 1].set_ylabel(f"{name}e [{unit}]")
        ax[i, 1].grid(True, alpha=0.3)
        ax[i, 0].grid(True, alpha=0.3)
        _shade_gamma(ax[i, 1], t, a["gamma"])
    ax[2, 0].set_xlabel("t [s]")
    ax[2, 1].set_xlabel("t [s]")
    paths.append(save_titled(fig, f"Tracking and errors: {title}", out_dir / "tracking.png", plt))

    fig, ax = plt.subplots(figsize=(10, 5))
    ax.plot(a["x_ref"][:, 0], a["x_ref"][:, 1], "k--", label="reference")
    ax.plot(a["x"][:, 0], a["x"][:, 1], "b", label="robot")
    g = a["gamma"].astype(bool)
    if np.any(g):
        ax.plot(a["x"][g, 0], a["x"][g, 1], "s", color="k", ms=2, label="Gamma = 1")
    for ob in getattr(scenario, "obstacles", []):
        corners = []
        for s_m, side in ((ob.s_m, -1), (ob.s_m + ob.length_m, -1), (ob.s_m + ob.length_m, 1), (ob.s_m, 1)):
            X, Y, psi = scenario.path.pose_at(s_m)
            off = ob.lateral_m + side * ob.width_m / 2.0
            corners.append((X - np.sin(psi) * off, Y + np.cos(psi) * off))
        ax.fill(*zip(*corners, strict=True), color="tab:red", alpha=0.6)
        ax.annotate(f"{ob.id} ({ob.width_m:g} x {ob.height_m:g} m)", corners[2], fontsize=7)
    # the wheels' tracks: the contact lines at +-d/2 beside the robot's centre (the footprint's width)
    half = 0.5 * np.where(np.isfinite(a["track_actual_m"]), a["track_actual_m"], a["track_m"])
    sn, cs = np.sin(a["x"][:, 2]), np.cos(a["x"][:, 2])
    for side, lab in ((1.0, "wheel tracks (+-d/2)"), (-1.0, None)):
        ax.plot(
            a["x"][:, 0] - side * sn * half, a["x"][:, 1] + side * cs * half, color="0.6", lw=0.8, label=lab
        )
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    xs = np.concatenate([a["x"][:, 0], a["x_ref"][:, 0]])
    ys = np.concatenate([a["x"][:, 1], a["x_ref"][:, 1]])
    span_x = float(np.nanmax(xs) - np.nanmin(xs)) if len(xs) else 0.0
    span_y = float(np.nanmax(ys) - np.nanmin(ys)) if len(ys) else 0.0
    if span_y >= 0.25 * span_x:
        ax.axis("equal")  # a 2-D path (curves, the route): true shape
    else:  # a lane change over tens of metres: Y stretched to the data, said in the title
        pad = max(0.5, 0.1 * span_y) + float(np.nanmax(half)) if len(half) else 0.5
        ax.set_ylim(float(np.nanmin(ys)) - pad, float(np.nanmax(ys)) + pad)
        title = f"{title}; Y axis stretched"
    ax.legend(fontsize=8)
    ax.set_title(f"Path: {title}")
    ax.grid(True, alpha=0.3)
    paths.append(save_figure(fig, out_dir / "path.png", plt))
    title = title.removesuffix("; Y axis stretched")

    fig, (ax, axh) = plt.subplots(1, 2, figsize=(12, 4), gridspec_kw={"width_ratios": [3, 1]})
    ok = a["solver_ok"].astype(bool)
    solve_ms = a["solve_s"] * 1e3
    period_ms = 1e3 * float(np.median(np.diff(t))) if len(t) > 1 else math.nan
    ax.plot(t, solve_ms, "b.", ms=2, label="solve time per cycle")
    if np.any(~ok):
        ax.plot(t[~ok], solve_ms[~ok], "rx", label="fallback (shifted previous solution)")
    if math.isfinite(period_ms):
        ax.axhline(period_ms, color="r", ls="--", lw=1)
        axh.axvline(period_ms, color="r", ls="--", lw=1)
        ax.text(t[0], period_ms, f" budget: {period_ms:.0f} ms period", color="r", va="bottom", fontsize=8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("solve time [ms]")
    ax.set_title(f"Controller time per cycle: {title}")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    finite = solve_ms[np.isfinite(solve_ms)]
    if len(finite):
        axh.hist(finite, bins=40, color="tab:blue")
        p50, p99 = np.percentile(finite, [50, 99])
        axh.set_title(f"p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {np.max(finite):.2f} ms", fontsize=9)
    axh.set_xlabel("solve time [ms]")
    axh.set_ylabel("cycles")
    axh.grid(True, alpha=0.3)
    fig.tight_layout()
    paths.append(save_figure(fig, out_dir / "solve_time.png", plt))

    # per wheel: torque, wheel speed against the body's speed, slip
    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    r_w = log.wheel_radius_m
    for i in range(4):
        ax[0].plot(t, a["u"][:, i], lw=0.9, label=f"W{i + 1}")
        w = a["x"][:, 6 + i]
        ax[1].plot(t, w * r_w if r_w else w, lw=0.9, label=f"W{i + 1}")
    ax[0].set_ylabel("motor torque [N m]")
    ax[0].legend(fontsize=8, ncol=4)
    if r_w:
        ax[1].plot(t, np.hypot(a["x"][:, 3], a["x"][:, 4]), "k--", lw=0.9, label="body speed")
        ax[1].set_ylabel("rim speed omega R [m/s]")
    else:
        ax[1].set_ylabel("wheel speed [rad/s]")
    ax[1].legend(fontsize=8, ncol=5)
    ax[2].plot(t, 100.0 * a["slip"], "m", lw=0.9)
    ax[2].set_ylabel("max |slip| so far [%]")
    ax[2].set_xlabel("t [s]")
    for x in ax:
        x.grid(True, alpha=0.3)
        _shade_gamma(x, t, a["gamma"])
    paths.append(save_titled(fig, f"Wheels: {title}", out_dir / "wheels.png", plt))

    if np.any(a["x_meas"][:, :3] != a["x"][:, :3]):  # an estimator between plant and controller
        fig, ax = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
        for i, (name, unit, k) in enumerate(labels):
            err = a["x_meas"][:, i] - a["x"][:, i]
            if i == 2:
                err = np.remainder(err + np.pi, 2.0 * np.pi) - np.pi
            ax[i].plot(t, err * k, "b", lw=0.8, label=f"estimate - true {name}")
            sd = a["x_std"][:, i] * k if "x_std" in a else np.full(len(t), np.nan)
            if np.any(np.isfinite(sd)):
                ax[i].fill_between(
                    t, -2 * sd, 2 * sd, color="tab:orange", alpha=0.3, label="+-2 sigma (covariance)"
                )
            ax[i].set_ylabel(f"{name} [{unit}]")
            ax[i].legend(fontsize=8, loc="upper right")
            ax[i].grid(True, alpha=0.3)
        ax[2].set_xlabel("t [s]")
        what = f"State estimate against the plant's true state: {title}"
        paths.append(save_titled(fig, what, out_dir / "estimate.png", plt))

    fig, ax = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    ax[0].step(t, a["gamma"], where="post")
    ax[0].set_ylabel("Gamma(t)")
    ax[0].set_ylim(-0.1, 1.1)
    ax[1].plot(t, a["track_m"], label="planned")
    if np.any(np.isfinite(a["track_actual_m"])):
        ax[1].plot(t, a["track_actual_m"], "--", label="plant (legs)")
    ax[1].set_ylabel("track d [m]")
    ax[1].legend(fontsize=8)
    ax[2].plot(t, a["body_raise_m"])
    ax[2].set_ylabel("body raise [m]")
    track_all = np.concatenate([a["track_m"], a["track_actual_m"][np.isfinite(a["track_actual_m"])]])
    for x, v in ((ax[1], track_all), (ax[2], a["body_raise_m"])):  # no 1e-12 offset axes when constant
        if len(v):
            x.ticklabel_format(axis="y", useOffset=False)
            x.set_ylim(float(np.min(v)) - 0.05, float(np.max(v)) + 0.05)
    ax[2].set_xlabel("t [s]")
    for x in ax:
        x.grid(True, alpha=0.3)
    paths.append(save_titled(fig, f"Event trigger and behaviours: {title}", out_dir / "gamma.png", plt))
    return paths


def _shade_gamma(ax, t, gamma) -> None:
    g = np.asarray(gamma).astype(bool)
    if not np.any(g):
        return
    edges = np.flatnonzero(np.diff(np.concatenate([[0], g.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.85", zorder=0)


def save_figure(fig, path: Path, plt) -> Path:
    """Write ``fig`` as a PNG (110 dpi) and close it."""
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save_titled(fig, title: str, path: Path, plt) -> Path:
    """``save_figure`` with ``title`` over the whole figure, laid out tightly."""
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path, plt)
