"""The indirect (error-state) Kalman filter in feedback form, with switchable updates.

One :meth:`IndirectKalmanFilter.step` per fixed-rate tick::

    nav propagate  (main system: encoders -> pose; gyro -> theta_G)      nav.py
    predict        P = F P F^T + Q                                        model.py / fast.py
    update A       z1 = dth_O - dpsi           (modes og, ogc; gated; K = (P H1^T + C)/S with
                                                C the slip/gyro noise shared by state and z1)
    feedback       pose -= dx..., params += deps...; error mean back to 0
    update B       z2 = wrap(theta - theta_C)  (mode ogc; gated, non-latching)
    feedback

The bridge steps through :meth:`IndirectKalmanFilter.step_accounted`: the same
step, plus the covariance of what the filter knows it did not observe (an encoder
gap, a rejected update A; :mod:`.unobserved`) added around it through
:meth:`IndirectKalmanFilter.inflate_pose`. The step's equations are shared with the batched filter.

Update outcomes in ``StepResult.updates``: ``applied``, ``rejected`` (gate; for update A the heading
then follows the gyro over that interval, nothing is learnt;
counted in ``counts``), ``skipped`` (input missing), ``off`` (mode), and for B
``reset`` (heading reset to a recovered compass). A non-finite gyro or compass
value is treated as missing; non-finite encoder increments or ``dt_s <= 0``
are a ValueError (a caller bug, not sensor data).

Modes: ``odometry`` (main system only, covariance still propagated),
``gyro`` (Borenstein's gyrodometry baseline: heading increments from the
calibrated gyro, distance from odometry, nothing learnt), ``og`` (update A),
``ogc`` (updates A and B).

Compass gate (never latches)::

    NIS_B = y^2 / (P22 + sigma_C^2): the plausibility of one reading, with the raw
    (not correlation-inflated) compass variance; the fusion itself uses R2.

    ok --NIS > gate--> rejecting --continuous rejection >= compass_fail_after_s--> failed
    ^                      |                                                        |
    +----NIS <= gate-------+<------------ NIS <= gate --------------------------------+
    +<--- compass_recover_consistent_n consecutive consistent readings: heading reset -+

"consistent" means consecutive innovations differ by at most
``sqrt(gate_b_chi2) * sqrt(2) * compass_std`` (the compass agrees with itself
while the filter dead-reckons); the reset sets the heading to the compass and
its variance to one compass reading's variance.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware_bridge.angles import wrap_pi
from firmware_bridge.fast_init import fast_init

from . import compiled, model, unobserved
from .calibration import Calibration
from .fast import Propagator, scalar_update
from .nav import KIND_GYRO_HEADING, KIND_ODOMETRY, NavState, propagate
from .noise import NoiseConfig
from .state import N_STATES, PARAMETER_STATES

__all__ = ["FilterConfig", "IndirectKalmanFilter", "StepResult", "MODES", "initial_covariance"]

MODES = ("odometry", "gyro", "og", "ogc")
# rows 0, 1, 2, 6 of C from (c0, c1, c2, c6, 0, 0): gather indices for a 9-vector
_C_ORDER = np.array([0, 1, 2, 4, 4, 4, 3, 5, 5])


@dataclass(frozen=True, slots=True)
class FilterConfig:
    mode: str = "ogc"
    wheelbase_nominal_m: float = 0.357
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    # chi-square (1 dof) NIS gates: 10.83 <-> p = 0.001 (3.29 sigma); 9.0 <-> p = 0.0027 (3 sigma)
    gate_a_chi2: float = 10.83
    gate_b_chi2: float = 9.0
    compass_fail_after_s: float = 5.0
    compass_recover_consistent_n: int = 10

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if not self.wheelbase_nominal_m > 0:
            raise ValueError(f"wheelbase_nominal_m must be > 0, got {self.wheelbase_nominal_m}")
        for name in ("gate_a_chi2", "gate_b_chi2", "compass_fail_after_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.compass_recover_consistent_n < 1:
            raise ValueError("compass_recover_consistent_n must be >= 1")

    @property
    def update_a_on(self) -> bool:
        return self.mode in ("og", "ogc")

    @property
    def update_b_on(self) -> bool:
        return self.mode == "ogc"


def initial_covariance(noise: NoiseConfig, calibration: Calibration | None) -> np.ndarray:
    """Start covariance: pose from the noise config (diagonal); parameters from a calibration file
    (diagonal, its variances) or else the prior's second-moment matrix (``NoiseConfig.prior_parameter_cov``)."""
    p = np.zeros((N_STATES, N_STATES))
    p[0, 0] = p[1, 1] = noise.initial_position_std_m ** 2
    p[2, 2] = p[6, 6] = noise.initial_heading_std_rad ** 2
    prior = noise.prior_parameter_var()
    if calibration is None:
        # Table 1's second moment about the nominal (zero) start values, cross terms included
        rows = np.array(PARAMETER_STATES)
        p[np.ix_(rows, rows)] = np.array(noise.prior_parameter_cov())
        return p
    for row, var, var0 in zip(PARAMETER_STATES, calibration.variances, prior):
        # a calibration file with a zero variance would freeze the parameter; keep a small floor
        p[row, row] = max(var, 1e-4 * var0)
    return p


@fast_init  # built once per tick (and mode)
@dataclass(frozen=True, slots=True)
class StepResult:
    t_s: float
    x_m: float
    y_m: float
    theta_rad: float  # wrapped to [-pi, pi)
    theta_gyro_rad: float  # wrapped to [-pi, pi)
    cov_pose: tuple[tuple[float, float, float], ...]  # (x, y, theta), m^2 / m rad / rad^2
    eps_r: float
    eps_l: float
    b_m: float
    eps_g: float
    bias_g_rad_s: float
    sigma_eps_r: float
    sigma_eps_l: float
    sigma_b_m: float
    sigma_eps_g: float
    sigma_bias_g_rad_s: float
    updates: Mapping[str, str]  # "A"/"B": applied | rejected | skipped | off | reset (B only)
    nis: Mapping[str, float | None]
    compass_state: str  # ok | rejecting | failed
    valid: bool

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, Mapping):
                value = dict(value)
            elif name == "cov_pose":
                value = [list(row) for row in value]
            out[name] = value
        return out


class IndirectKalmanFilter:
    """Error-state filter around the odometry main system (see module docstring)."""

    def __init__(self, config: FilterConfig, *, pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 calibration: Calibration | None = None) -> None:
        self.config = config
        cal = calibration if calibration is not None else Calibration()
        x, y, theta = (float(v) for v in pose)
        self.nav = NavState(x, y, theta, theta, *cal.values)
        self.P = initial_covariance(config.noise, calibration)
        self._prop = Propagator(config.noise.parameter_rw_var_per_s())
        self._kind = KIND_GYRO_HEADING if config.mode == "gyro" else KIND_ODOMETRY
        self._a_on = config.update_a_on
        self._b_on = config.update_b_on
        self._compass_std_rad = math.radians(config.noise.compass_std_deg)
        self.compass_state = "ok"
        self._reject_since_s = math.nan
        self._consistent_n = 0
        self._last_innovation = math.nan
        self.counts = {"A_applied": 0, "A_rejected": 0, "B_applied": 0, "B_rejected": 0, "B_resets": 0}
        self.last_rejected_a_rad = math.nan  # the innovation of the newest rejected update A
        self.last_rejected_a_s = math.nan  # and its innovation variance S
        self._last_rates = (0.0, 0.0)  # (speed m/s, yaw rate rad/s) of the newest increment (gap bounds)
        self._rejected_run = unobserved.RejectionRun()  # rejected updates A since the last applied one

    # -- feedback --------------------------------------------------------------------------
    def _feedback(self, dx: np.ndarray) -> None:
        d = dx.tolist()
        nav = self.nav
        nav.x_m -= d[0]
        nav.y_m -= d[1]
        nav.theta_rad -= d[2]
        nav.eps_r += d[3]
        nav.eps_l += d[4]
        nav.b_m += d[5]
        nav.theta_gyro_rad -= d[6]
        nav.eps_g += d[7]
        nav.bias_g_rad_s += d[8]

    # -- the step ------------------------------------------------------------------------------
    def advance(self, t_s: float, dt_s: float, d_left_m: float, d_right_m: float,
                dpsi_rad: float | None, compass_heading_rad: float | None
                ) -> tuple[str, str, float | None, float | None]:
        """One step without building a result: returns (update A, update B, NIS A, NIS B)."""
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        if not (math.isfinite(d_left_m) and math.isfinite(d_right_m)):
            raise ValueError(f"encoder increments must be finite, got {d_left_m!r}, {d_right_m!r}")
        if dpsi_rad is not None and not math.isfinite(dpsi_rad):
            dpsi_rad = None
        if compass_heading_rad is not None and not math.isfinite(compass_heading_rad):
            compass_heading_rad = None
        cfg = self.config
        noise = cfg.noise
        inc = propagate(self.nav, self._kind, dt_s, d_left_m, d_right_m, dpsi_rad, cfg.wheelbase_nominal_m)
        self._prop.set_dt(dt_s)
        g_entries = model.noise_entries(inc)
        variances = model.noise_variances(inc, noise)
        self.P = self._prop.predict(self.P, inc.kind, model.transition_entries(inc), g_entries, variances)
        upd_a = upd_b = "off"
        nis_a = nis_b = None
        if self._a_on:
            if dpsi_rad is None:
                upd_a = "skipped"
            else:
                h3, h4, h5, h7, h8 = model.h_update_a_entries(inc)
                c = model.cross_covariance_a(inc, noise, g_entries, variances)
                # u = P H^T + C, C = cov(state, measurement noise) in rows 0, 1, 2, 6 (model.py);
                # H C = 0: S needs no C term
                if compiled.AVAILABLE:
                    u, hph = compiled.update_a_vector_kernel(self.P, h3, h4, h5, h7, h8, *c)
                else:
                    h = np.array((0.0, 0.0, 0.0, h3, h4, h5, 0.0, h7, h8))
                    u = self.P.dot(h)
                    hph = float(h.dot(u))
                    u += np.array(c + (0.0, 0.0))[_C_ORDER]
                s = hph + model.r_update_a(inc, noise)
                y = inc.dtheta_odo_rad - inc.dpsi_rad
                nis_a = y * y / s
                if nis_a <= cfg.gate_a_chi2:
                    self.P, dx = scalar_update(self.P, u, s, y)
                    self._feedback(dx)
                    upd_a = "applied"
                    self.counts["A_applied"] += 1
                else:
                    # The encoders and the gyro disagree beyond the gate: a bump or a slip turned the
                    # robot in a way the encoders did not see. Learn nothing from it, but follow the gyro
                    # over this interval (gyrodometry), and the heading carries the gyro increment's noise.
                    upd_a = "rejected"
                    self.counts["A_rejected"] += 1
                    self.last_rejected_a_rad = y
                    self.last_rejected_a_s = s
                    self.nav.theta_rad -= y
                    self.P[2, 2] += noise.gyro_arw_rad_per_rtsec ** 2 * dt_s
        if self._b_on:
            if compass_heading_rad is None:
                upd_b = "skipped"
            else:
                upd_b, nis_b = self._update_compass(t_s, dt_s, compass_heading_rad)
        return upd_a, upd_b, nis_a, nis_b

    def _update_compass(self, t_s: float, dt_s: float, heading_rad: float) -> tuple[str, float]:
        cfg = self.config
        r = model.r_update_b(cfg.noise, dt_s)
        y = wrap_pi(self.nav.theta_rad - heading_rad)
        u = self.P[:, 2].copy()
        p22 = float(u[2])
        s = p22 + r
        # gate on one reading's plausibility (raw variance); fuse with the correlation-inflated R
        nis = y * y / (p22 + cfg.noise.compass_var_rad2)
        if nis <= cfg.gate_b_chi2:
            self.P, dx = scalar_update(self.P, u, s, y)
            self._feedback(dx)
            self.compass_state = "ok"
            self._reject_since_s = math.nan
            self.counts["B_applied"] += 1
            return "applied", nis
        self.counts["B_rejected"] += 1
        if self.compass_state == "ok":
            self.compass_state = "rejecting"
            self._reject_since_s = t_s
        if self.compass_state == "rejecting":
            if t_s - self._reject_since_s >= cfg.compass_fail_after_s:
                self.compass_state = "failed"
                self._consistent_n = 0
                self._last_innovation = y
            return "rejected", nis
        # failed: watch whether the compass agrees with itself again
        limit = math.sqrt(cfg.gate_b_chi2) * math.sqrt(2.0) * self._compass_std_rad
        if abs(wrap_pi(y - self._last_innovation)) <= limit:
            self._consistent_n += 1
        else:
            self._consistent_n = 0
        self._last_innovation = y
        if self._consistent_n >= cfg.compass_recover_consistent_n:
            self._reset_heading(y)
            return "reset", nis
        return "rejected", nis

    def _reset_heading(self, innovation_rad: float) -> None:
        """Set the heading to the compass: theta -= y; its error is now one compass reading's."""
        self.nav.theta_rad -= innovation_rad
        p = self.P.copy()
        p[2, :] = 0.0
        p[:, 2] = 0.0
        p[2, 2] = self._compass_std_rad ** 2
        self.P = p
        self.compass_state = "ok"
        self._reject_since_s = math.nan
        self._consistent_n = 0
        self.counts["B_resets"] += 1

    def step(self, t_s: float, dt_s: float, d_left_m: float, d_right_m: float,
             dpsi_rad: float | None, compass_heading_rad: float | None) -> StepResult:
        """Advance one tick; ``dpsi_rad`` is the raw gyro integral over the same interval
        (None when stale), ``compass_heading_rad`` theta_C (None when not fresh)."""
        upd_a, upd_b, nis_a, nis_b = self.advance(t_s, dt_s, d_left_m, d_right_m, dpsi_rad,
                                                  compass_heading_rad)
        return self.result(t_s, {"A": upd_a, "B": upd_b}, {"A": nis_a, "B": nis_b})

    def step_accounted(self, t_s: float, dt_s: float, d_left_m: float, d_right_m: float,
                       dpsi_rad: float | None, compass_heading_rad: float | None, *,
                       gap_s: float = 0.0) -> StepResult:
        """:meth:`step` plus the covariance of what was not observed (:mod:`.unobserved`).

        ``gap_s``: seconds before this increment's start that no increment covers (the
        encoder reference was reset): the pose block of the last increment's speed and
        yaw rate over ``gap_s`` is added first. After a rejected update A the block of
        its innovation is added ((|y| - sqrt(gate * S))^2 on the heading, (lever*y)^2
        on the position), and when the gyro is unavailable at the end of a run of
        rejections, the rest of the heading variance that run owes
        (:class:`.unobserved.RejectionRun`). The equations of :meth:`step` (shared with
        the batched filter) are unchanged; this is the bridge's entry point.
        """
        noise = self.config.noise
        if gap_s > 0.0:
            self.inflate_pose(unobserved.gap_inflation(gap_s, *self._last_rates))
        upd_a, upd_b, nis_a, nis_b = self.advance(t_s, dt_s, d_left_m, d_right_m, dpsi_rad, compass_heading_rad)
        if upd_a == "rejected":
            # the heading followed the gyro: right after a bump, wrong by y after a corrupted gyro reading;
            # it owes the disagreement beyond the gate squared now, and the rest of the run's summed
            # error if the gyro is then found faulty
            y = self.last_rejected_a_rad
            owed = self._rejected_run.rejected(y, math.sqrt(self.config.gate_a_chi2 * self.last_rejected_a_s))
            self.inflate_pose(unobserved.rejected_a_inflation(y, noise.bump_lever_arm_m, owed))
        elif upd_a == "applied":
            self._rejected_run.applied()
        elif upd_a == "skipped":  # the gyro is unavailable: a run of rejections before it was the fault's
            owed = self._rejected_run.gyro_lost()
            if owed > 0.0:
                self.inflate_pose(unobserved.rejected_a_inflation(0.0, 0.0, owed))
        b = self.config.wheelbase_nominal_m
        self._last_rates = (0.5 * (d_left_m + d_right_m) / dt_s, (d_right_m - d_left_m) / (b * dt_s))
        return self.result(t_s, {"A": upd_a, "B": upd_b}, {"A": nis_a, "B": nis_b})

    def inflate_pose(self, block: Any) -> None:
        """Add a symmetric positive semi-definite 3x3 block (x, y, theta) to the pose covariance.

        For errors the model knows it did not propagate; P stays symmetric positive definite.
        """
        q = np.asarray(block, dtype=float)
        if q.shape != (3, 3) or not np.all(np.isfinite(q)) or not np.array_equal(q, q.T) \
                or np.linalg.eigvalsh(q).min() < -1e-15 * max(1.0, float(np.abs(q).max())):
            raise ValueError(f"need a finite symmetric positive semi-definite 3x3 block, got {block!r}")
        p = self.P.copy()
        p[:3, :3] += q
        self.P = p

    def set_gyro_bias_prior(self, bias_rad_s: float, variance_rad2_s2: float) -> None:
        """Restart the gyro-bias estimate from an independent measurement (the null at standstill).

        The bias row and column of P are cleared (the old correlations belonged to the
        old null) and the variance set: a principal-submatrix change that keeps P
        positive definite.
        """
        if not (math.isfinite(bias_rad_s) and variance_rad2_s2 > 0.0):
            raise ValueError(f"need a finite bias and a variance > 0, got {bias_rad_s!r}, {variance_rad2_s2!r}")
        p = self.P.copy()
        p[8, :] = 0.0
        p[:, 8] = 0.0
        p[8, 8] = variance_rad2_s2
        self.P = p
        self.nav.bias_g_rad_s = float(bias_rad_s)

    # -- reporting ---------------------------------------------------------------------------------
    def calibration(self) -> Calibration:
        """The current parameter estimates and their variances (for Calibration.save)."""
        n = self.nav
        d = np.diag(self.P)
        return Calibration(n.eps_r, float(d[3]), n.eps_l, float(d[4]), n.b_m, float(d[5]), n.eps_g,
                           float(d[7]), n.bias_g_rad_s, float(d[8]))

    def result(self, t_s: float, updates: Mapping[str, str], nis: Mapping[str, float | None]) -> StepResult:
        n = self.nav
        p = self.P
        rows = p.tolist()
        diag = [rows[i][i] for i in range(N_STATES)]
        valid = (math.isfinite(float(p.sum())) and min(diag) >= 0.0
                 and math.isfinite(n.x_m + n.y_m + n.theta_rad))
        sig = [math.sqrt(abs(v)) if math.isfinite(v) else math.nan for v in diag]
        cov = (tuple(rows[0][:3]), tuple(rows[1][:3]), tuple(rows[2][:3]))
        return StepResult(t_s, n.x_m, n.y_m, wrap_pi(n.theta_rad), wrap_pi(n.theta_gyro_rad),
                          cov, n.eps_r, n.eps_l, n.b_m, n.eps_g, n.bias_g_rad_s,
                          sig[3], sig[4], sig[5], sig[7], sig[8], dict(updates), dict(nis),
                          self.compass_state, valid)
