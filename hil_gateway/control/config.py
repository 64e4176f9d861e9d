"""Controller configuration: horizons, weights, solver choice; presets No.1 and No.2 (paper, section 4.2)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

SOLVERS = ("rti", "ipopt", "fatrop")


@dataclass(frozen=True)
class ControllerConfig:
    """Configuration of the event-based MPC (eqs 12-15).

    Attributes:
        name: preset name ("no1", "no2" or user's).
        np_steps: prediction steps Np.
        nc_steps: control steps Nc; the input of step Nc-1 is held until Np (move blocking).
        dt_s: MPC sample time = control period, s (20 ms: the service's 50 Hz cycle, docs/controller.md).
        solver: "rti" (real-time iteration, condensed dense QP), "ipopt" or "fatrop" (the full NLP solved
            to convergence, baselines; fatrop_solver.py).
        q_pos: Q[0] of the paper's Q = diag(1.0, 10.0): weight of the position error (X and Y).
        q_yaw: Q[1]: weight of the yaw error.
        r_u: R = r_u I (4x4) on the motor torques.
        s_factor: terminal weight S = s_factor Q at t_{j+1} (eq 12).
        pos_scale_m, yaw_scale_rad, torque_scale_nm: normalisation of e and u before Q and R apply
            (the paper gives no units; see docs/controller.md).
        u_min_nm, u_max_nm: input bounds U (eq 15), N m per motor.
        horizon_cut: cut the horizon at the next switch time t_i (eq 13).
        min_horizon_steps: floor of the cut horizon, steps (a horizon of 1-2 steps is not controllable).
        timeout_s: a solve slower than this is discarded for the shifted previous solution (None: none).
        qp_solver: casadi conic plugin for the RTI QP ("daqp", "qpoases", "qrqp").
        startup_iterations: RTI iterations at the first cycle (no warm start yet).
        rti_iterations: SQP iterations per cycle (1 = real-time iteration).
        ipopt_max_iter, ipopt_tol: IPOPT baseline options.
        ipopt_hessian: "exact" (default) or "limited-memory" (IPOPT's L-BFGS).
        idle_block_weight: weight pulling inputs that no longer act inside a cut horizon to their
            previous value (keeps the QP strictly convex), per (N m / torque_scale)^2.
        slip_weight, slip_scale_mps: weight w_s = slip_weight / slip_scale^2 of the wheels' slip
            velocities (soft state set chi of eq 14, docs/controller.md).
        slip_deadband_mps: only the slip velocity beyond +-this (m/s) is penalised (a soft bound, not a
            slip regulator): a quadratic penalty on the whole measured slip velocity, a difference of
            two sensors (INS velocity, encoder wheel speed), made the CAN loop a limit cycle. 0.06 m/s:
            3 sigma of the INS velocity noise (0.02 m/s RMS, 2 sigma at 0.03), docs/controller.md.
        slip_deadband_ratio, slip_deadband_min_mps: at low speed the band narrows to ratio x the robot's
            measured speed, not below the minimum (``slip_band_mps``): the tire force follows the slip
            ratio, and 0.06 m/s at 0.4 m/s is already 15 % (past the dry-asphalt peak of the Burckhardt
            curve); 0.04 reaches the full band at 1.5 m/s, 0.02 m/s is 1 sigma of the velocity noise.
        traction_factor: the motor torque is further bounded to this fraction of the torque that
            reaches the tire's peak friction with a quarter of the weight per wheel (controller.
            traction_torque_limit_nm); None: the eq 15 bounds only. With U = [-10, 10] N m the wheels
            can spin (10 N m is about 4.5 times the dry-asphalt limit) and the linearised model, which
            does not see the friction peak, asks for exactly that from a standstill.
        stale_repeats, stale_speed_mps: with stale_repeats > 0, a measured state that comes
            bit-identical stale_repeats times in a row while the robot moves faster than stale_speed_mps
            (body or wheel rim speed, m/s) is a frozen estimate and treated as a bad state. 0 (default):
            off; the service's supervisor watches each feedback stream's age instead.
        du_weight, du_scale_nm: input-rate penalty w_du = du_weight / du_scale^2 on the change of the
            torque from one control step to the next (and from the torque applied last cycle): keeps
            sensor noise from becoming torque noise (1 cm of position noise moved the first torque by
            0.22 N m without it, 0.022 N m with it; docs/controller.md "Weights from the sensor noise").
        guess_substeps: linearly-implicit Euler sub-steps of the guess integrator (cold-start rollout,
            new last node of the shifted trajectory); one 20 ms step is chaotic in turns of R <= 4 m.
        first_stage_newton: Newton iterations on the first stage from the measured state.
        line_search: backtracking on the merit function (``RtiSolver``); off: always the full step.
        merit_gap_weight: floor of the merit's penalty weight per state, per state scale (mpc.
            state_scales) of gap; merit_multiplier_factor: the weight is at least this times the gap
            multiplier estimate (exact penalty: > 1).
        merit_gap_tol: a step whose gap penalty is below this (cost units: 1 = 1 cm of error at one
            stage) is accepted without the Armijo test.
        armijo_eta, max_backtracks: sufficient decrease factor; step halvings before a step is rejected.
        diverge_pos_m, diverge_speed_mps, diverge_slip_mps: a plan is diverging if a predicted pose is
            this much further from the reference than the measured one, a speed (body or rim) beyond,
            or a slip velocity beyond.
        cost_growth_factor, cost_growth_cycles: ... or if its cost grows by this factor in this many
            cycles in a row.
        reinit_on_divergence: on a diverging plan, re-initialise once from a safe guess (the last
            applied torque held, rolled out from the measured state) before the fallback.
        integral_grade_radpms, integral_grade_limit_rad: integral action along the path as a disturbance
            in the prediction: the model's grade parameter is -k_g int e_along (rad per m s), clamped; it
            stands for any unmodelled longitudinal load (slope, rolling resistance, a drive's torque
            error), so the plan holds the torque the load needs without a lag to justify it.
        integral_gain_along_1ps: alternative along-path integral action, 1/s: the target moves by
            -k_i int e_along (default 0: with the input-rate term it left 6 cm transients on the route's
            slope against 2.2 cm with the grade estimate).
        integral_gain_lateral_1ps: the same across the path (default 0: the lateral error is corrected
            through the heading target, below).
        heading_gain_radpm, integral_gain_heading_radpms: heading target offset -(k_p e_lat_filtered +
            k_i int e_lat), rad per m and per m s: cross-track correction with integral action, so that a
            steering bias or a side slope leaves no steady lateral error (docs/controller.md).
        lateral_filter_s: time constant of the low-pass on the lateral error for k_p, s.
        heading_error_max_m: the lateral error is clipped to +-this for k_p (large offsets are the MPC's
            own position cost's business; a larger heading offset there spun the wheels).
        integral_min_speed_mps: the integrators hold while the reference is slower than this.
        heading_fade_speed_mps: the heading target offset is scaled by v_ref / this below it (0 at rest): a
            lateral error is corrected through the heading only while the robot drives; at a standstill
            the offset would only yaw the robot in place by torque vectoring (torque building up at the end
            of the path and a wheel slipping at a start from rest).
        integral_limit_m, integral_limit_rad: clamps of the target shift and the heading offset.
        integral_freeze_m: the integrators hold while the error is beyond this (start-up, stops).
    """

    name: str = "no1"
    np_steps: int = 60
    nc_steps: int = 30
    dt_s: float = 0.02
    solver: str = "rti"
    q_pos: float = 1.0
    q_yaw: float = 10.0
    r_u: float = 1.0
    s_factor: float = 50.0
    pos_scale_m: float = 0.01
    yaw_scale_rad: float = 0.0175
    torque_scale_nm: float = 0.5
    u_min_nm: float = -10.0
    u_max_nm: float = 10.0
    horizon_cut: bool = True
    min_horizon_steps: int = 10
    timeout_s: float | None = None
    qp_solver: str = "daqp"
    startup_iterations: int = 5
    rti_iterations: int = 1
    ipopt_max_iter: int = 200
    ipopt_tol: float = 1e-8
    ipopt_hessian: str = "exact"
    idle_block_weight: float = 1.0
    slip_weight: float = 30.0
    slip_scale_mps: float = 0.02
    slip_deadband_mps: float = 0.06
    slip_deadband_ratio: float = 0.04
    slip_deadband_min_mps: float = 0.02
    traction_factor: float | None = 0.8
    stale_repeats: int = 0
    stale_speed_mps: float = 0.05
    du_weight: float = 1.0
    du_scale_nm: float = 0.05
    guess_substeps: int = 4
    first_stage_newton: int = 3
    line_search: bool = True
    merit_gap_weight: float = 1.0
    merit_multiplier_factor: float = 1.5
    merit_gap_tol: float = 1.0
    armijo_eta: float = 1e-4
    max_backtracks: int = 3
    diverge_pos_m: float = 1.0
    diverge_speed_mps: float = 5.0
    diverge_slip_mps: float = 0.5
    cost_growth_factor: float = 100.0
    cost_growth_cycles: int = 3
    reinit_on_divergence: bool = True
    integral_gain_along_1ps: float = 0.0
    integral_grade_radpms: float = 6.0
    integral_grade_limit_rad: float = 0.5
    integral_gain_lateral_1ps: float = 0.0
    integral_gain_heading_radpms: float = 0.04
    heading_gain_radpm: float = 0.3
    heading_error_max_m: float = 0.1
    lateral_filter_s: float = 0.5
    integral_min_speed_mps: float = 0.1
    heading_fade_speed_mps: float = 0.3
    integral_limit_m: float = 0.3
    integral_limit_rad: float = 0.05
    integral_freeze_m: float = 0.3

    def slip_band_mps(self, speed_mps: float) -> float:
        """The slip dead band at the robot's speed, m/s: ratio x |speed| within [min, slip_deadband_mps]."""
        band = self.slip_deadband_ratio * abs(float(speed_mps)) if math.isfinite(speed_mps) else 0.0
        return min(max(band, self.slip_deadband_min_mps), self.slip_deadband_mps)

    def validate(self) -> None:
        """Raise ValueError on an inconsistent configuration."""
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if not (1 <= self.nc_steps <= self.np_steps):
            raise ValueError(f"need 1 <= Nc <= Np, got Nc={self.nc_steps}, Np={self.np_steps}")
        if not self.dt_s > 0:
            raise ValueError("dt_s must be > 0")
        if not self.u_min_nm < self.u_max_nm:
            raise ValueError("u_min_nm must be < u_max_nm")
        if min(self.q_pos, self.q_yaw, self.r_u) <= 0 or self.s_factor < 0:
            raise ValueError("weights must be > 0 (Q, R positive definite, S >= 0)")
        if self.ipopt_hessian not in ("exact", "limited-memory"):
            raise ValueError("ipopt_hessian must be 'exact' or 'limited-memory'")
        if self.traction_factor is not None and not 0.0 < self.traction_factor <= 1.0:
            raise ValueError("traction_factor must be in (0, 1] or None")
        if self.slip_deadband_mps < 0.0 or self.stale_repeats < 0:
            raise ValueError("slip_deadband_mps and stale_repeats must be >= 0")
        if self.slip_deadband_ratio < 0.0 or not 0.0 <= self.slip_deadband_min_mps <= self.slip_deadband_mps:
            raise ValueError(
                "need slip_deadband_ratio >= 0 and 0 <= slip_deadband_min_mps <= slip_deadband_mps"
            )
        if not 1 <= self.min_horizon_steps <= self.np_steps:
            raise ValueError("min_horizon_steps must be in [1, Np]")

    @classmethod
    def preset(cls, name: str, **overrides) -> ControllerConfig:
        """Controller No.1 (Np=60, Nc=30) or No.2 (Np=20, Nc=5) of the paper, with field overrides."""
        presets = {"no1": dict(np_steps=60, nc_steps=30), "no2": dict(np_steps=20, nc_steps=5)}
        if name not in presets:
            raise ValueError(f"unknown controller preset {name!r}; known: {sorted(presets)}")
        cfg = replace(cls(name=name, **presets[name]), **overrides)
        cfg.validate()
        return cfg
