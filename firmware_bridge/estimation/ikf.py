"""The indirect (error-state) Kalman filter in feedback form, with switchable updates.

One :meth:`IndirectKalmanFilter.step` per fixed-rate tick::

    nav propagate  (main system: encoders -> pose; gyro -> theta_G)      nav.py
    predict        P = F P F^T + Q                                        model.py / fast.py
    update A       z1 = dth_O - dpsi           (modes og, ogc; gated; K = (P H1^T + C)/S with
                                                C the slip/gyro noise shared by state and z1)
    feedback       pose -= dx..., params += deps...; error mean back to 0
    update B       z2 = wrap(theta - theta_C)  (mode ogc; gated, non-latching)
    feedback
    update C       z3 = E - T, along and across the track (modes oga, ogca; accel_update.py: the encoders'
                   translation against the accelerometer's; gated, a rejected one follows the accelerometer)
    feedback, and the accelerometer's velocity carried to the interval's end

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
``ogc`` (updates A and B; the compass deviation carried as consider states, not estimated: the
``compass_deviation`` block with ``consider`` set, blocks.py; ``unlearnt_deviation = "dwell"`` is the nine-state
ogc of the last round, which weights each reading by the time spent at its heading instead, model.py),
``ogcd`` (updates A and B with the compass deviation
as six more states, ``deviation.py``: the nine states plus the
``compass_deviation`` block of ``blocks.py``; update B then uses the deviation
model, the reading's age and the residual compass noise instead of the
correlation-inflated accuracy). odometry, gyro, og and the dwell ogc are the nine-state filter whose
arithmetic :mod:`.fast` and :mod:`.compiled` serve; ``ogcd`` and ``ogc`` run the same code on
15 states (both kernels take any size; ogc with the block's gain rows zero,
:func:`.fast.scalar_update_consider`). ``oga`` (A and C) and ``ogca`` (A, B and C) add
the ``accel`` block (``accel_update.py``: the accelerometer's velocity and bias per axis,
13 states) and update C from the tick's accelerometer increment; ogca carries the deviation
block after it, as ogc does.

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

from . import accel_update, compiled, deviation, model, second_order, unobserved
from .blocks import StateBlock, StateLayout
from .calibration import Calibration
from .fast import Propagator, scalar_update, scalar_update_consider
from .nav import KIND_GYRO_HEADING, KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO, NavState, propagate
from .noise import NoiseConfig
from .state import N_STATES, PARAMETER_STATES

__all__ = ["FilterConfig", "IndirectKalmanFilter", "StepResult", "MODES", "MODE_BLOCKS", "initial_covariance",
           "layout_for"]

MODES = ("odometry", "gyro", "og", "ogc", "ogcd", "oga", "ogca")
#: the state blocks (blocks.py) each mode adds to the nine base states
MODE_BLOCKS: dict[str, tuple[str, ...]] = {"ogcd": (deviation.BLOCK_NAME,),
                                           # update C (accel_update.py): the accelerometer's velocity and bias
                                           "oga": (accel_update.BLOCK_NAME,), "ogca": (accel_update.BLOCK_NAME,)}
#: how ogc and ogca (update B without learning the deviation) allow for the compass deviation: "consider"
#: (ogcd's deviation block carried as consider states, blocks.py) or "dwell" (no block; the reading's noise
#: inflated by the time spent at its heading, model.py: the last round's ogc)
UNLEARNT_DEVIATION = ("consider", "dwell")
#: prior sigmas of the deviation coefficients B, C, D, E (deg) when neither config nor a calibration file
#: gives them: the emulated CMPS03's one-cycle deviation has amplitude U(0, 3) deg at a uniform phase, so
#: B = amp cos(phase) has an RMS of sqrt(E[amp^2] / 2) = 1.22 deg; D, E (soft iron, smaller on a robot than
#: the motors' and steel's one-cycle term): a guess, half of it. ogc carries them as consider states, so the
#: prior is what it allows for all run long: a wider one (1.5, 1.5, 1.0, 1.0 before) left ogc conservative
#: at the end of the rectangle (pose NEES 2.29 below the 50-run band's 2.36; 2.43 with these, seeds 401-450)
DEVIATION_PRIOR_STD_DEG = (1.22, 1.22, 0.5, 0.5)
#: prior sigma of the compass offset's error a (deg) when nothing derives it: a configured offset's accuracy
#: (unknown; 0.3). A captured offset is the mean of the readings at standstill, whose error the station
#: derives from their number (runtime/assembly.py, compass_offset_error_std_deg: 20 readings of 1 deg, 0.22)
OFFSET_ERROR_STD_DEG = 0.3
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
    # -- ogcd: the deviation's prior (B, C, D, E; rad; deviation.py), unless a calibration file has them,
    #    and the sigma of the offset's error a (its mean is 0: the offset is what it is)
    compass_deviation_prior_rad: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    compass_deviation_prior_std_rad: tuple[float, ...] = tuple(math.radians(v) for v in DEVIATION_PRIOR_STD_DEG)
    compass_offset_error_std_rad: float = math.radians(OFFSET_ERROR_STD_DEG)
    #: the compass offset was captured at the start heading ("auto"): deviation A cancels (deviation.py)
    compass_offset_captured: bool = True
    #: the driver's heading offset (deg) for a reading given without its bearing (ogcd; API use)
    compass_offset_deg: float = 0.0
    # -- update C (oga, ogca; accel_update.py): its gate (chi-square, 1 dof; 9.0 <-> p = 0.0027) and where the
    #    accelerometer sits from the wheel-axis centre (x forward, y left, m; its height does not enter)
    gate_c_chi2: float = 9.0
    accel_lever_arm_m: tuple[float, float] = (0.0, 0.0)
    #: a channel of C rejected without a break this long restarts (the gate never latches; accel_update.py)
    accel_reset_after_s: float = 1.0
    #: ogc's and ogca's compass deviation (UNLEARNT_DEVIATION): consider states, or the dwell rule
    unlearnt_deviation: str = "consider"
    #: the modes without a compass (odometry, gyro, og) report a pose covariance with the heading error's
    #: second order in the position (second_order.py); P, the gains and the estimates are the same either way
    heading_second_order: bool = True

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.unlearnt_deviation not in UNLEARNT_DEVIATION:
            raise ValueError(f"unlearnt_deviation must be one of {UNLEARNT_DEVIATION}, got {self.unlearnt_deviation!r}")
        if not self.wheelbase_nominal_m > 0:
            raise ValueError(f"wheelbase_nominal_m must be > 0, got {self.wheelbase_nominal_m}")
        for name in ("gate_a_chi2", "gate_b_chi2", "gate_c_chi2", "compass_fail_after_s", "accel_reset_after_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.compass_recover_consistent_n < 1:
            raise ValueError("compass_recover_consistent_n must be >= 1")
        for name in ("compass_deviation_prior_rad", "compass_deviation_prior_std_rad"):
            values = getattr(self, name)
            if len(values) != 4 or not all(math.isfinite(v) for v in values):
                raise ValueError(f"{name} needs four finite numbers (B, C, D, E), got {values!r}")
        if min(self.compass_deviation_prior_std_rad) <= 0.0 or not self.compass_offset_error_std_rad > 0.0:
            raise ValueError("compass_deviation_prior_std_rad and compass_offset_error_std_rad must be > 0")
        if len(self.accel_lever_arm_m) != 2 or not all(math.isfinite(v) for v in self.accel_lever_arm_m):
            raise ValueError(f"accel_lever_arm_m needs two finite numbers (x, y), got {self.accel_lever_arm_m!r}")

    def deviation_second_moments(self) -> tuple[float, ...]:
        """E[a^2], E[B^2], ... E[E^2] under the config prior (rad^2): what ogc's compass noise includes."""
        means = (0.0, *self.compass_deviation_prior_rad)
        stds = (self.compass_offset_error_std_rad, *self.compass_deviation_prior_std_rad)
        return tuple(s * s + m * m for s, m in zip(stds, means))

    @property
    def update_a_on(self) -> bool:
        return self.mode in ("og", "ogc", "ogcd", "oga", "ogca")

    @property
    def update_b_on(self) -> bool:
        return self.mode in ("ogc", "ogcd", "ogca")

    @property
    def update_c_on(self) -> bool:
        return self.mode in ("oga", "ogca")

    @property
    def block_names(self) -> tuple[str, ...]:
        """The state blocks this config's mode adds to the nine (MODE_BLOCKS; ogc's consider block)."""
        blocks = MODE_BLOCKS.get(self.mode, ())
        if self.mode in ("ogc", "ogca") and self.unlearnt_deviation == "consider":
            return (*blocks, deviation.BLOCK_NAME)  # ogca: after the accelerometer's (accel_update.py)
        return blocks


def layout_for(config: FilterConfig, calibration: Calibration | None = None) -> StateLayout:
    """The state layout of ``config.mode``: the nine states plus the mode's blocks, each block's prior
    from the calibration file when it has the block's values, else from the config."""
    blocks: list[StateBlock] = []
    for name in config.block_names:
        if name == deviation.BLOCK_NAME:
            mean, std = config.compass_deviation_prior_rad, config.compass_deviation_prior_std_rad
            if calibration is not None and calibration.deviation is not None and calibration.deviation_var is not None:
                floor = [1e-4 * s * s for s in std]  # as for the parameters: a zero variance would freeze it
                mean = calibration.deviation
                std = tuple(math.sqrt(max(v, f)) for v, f in zip(calibration.deviation_var, floor))
            # the offset's error a and the latency tau are this run's (a new offset and module clock phase each
            # start): never from the file; tau uniform in [0, T_update]
            noise = config.noise
            period = noise.compass_update_period_s
            rw = noise.compass_deviation_rw_std_rad_per_rtsec
            blocks.append(deviation.deviation_block(
                (0.0, *mean, 0.5 * period), (config.compass_offset_error_std_rad, *std, period / math.sqrt(12.0)),
                (rw, rw, rw, rw, rw, noise.compass_lag_rw_std_s_per_rtsec), consider=config.mode != "ogcd"))
        elif name == accel_update.BLOCK_NAME:
            blocks.append(accel_update.accel_block(config.noise))
    return StateLayout.of(blocks)


def initial_covariance(noise: NoiseConfig, calibration: Calibration | None,
                       layout: StateLayout | None = None) -> np.ndarray:
    """Start covariance: pose from the noise config (diagonal); parameters from a calibration file
    (diagonal, its variances) or else the prior's second-moment matrix (``NoiseConfig.prior_parameter_cov``);
    the layout's blocks (if any) after them, diagonal, their prior variances."""
    n = N_STATES if layout is None else layout.n_states
    p = np.zeros((n, n))
    if layout is not None:
        for block in layout.blocks:
            cols = layout.columns(block.name)
            p[cols, cols] = np.diag(block.prior_var)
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
    #: the block states' estimates and sigmas by name (mode ogcd: dev_b_rad ...), empty for the nine-state modes
    extra: Mapping[str, float] = field(default_factory=dict)
    extra_sigma: Mapping[str, float] = field(default_factory=dict)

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
        #: the state layout: the nine states, plus the mode's blocks (ogcd: the compass deviation)
        self.layout = layout_for(config, calibration)
        extended = self.layout.extended
        self.P = initial_covariance(config.noise, calibration, self.layout if extended else None)
        #: the block states' estimates, in layout order (empty for the nine-state modes)
        self.extra = np.array([v for b in self.layout.blocks for v in b.prior_mean], dtype=float)
        self._prop = Propagator(config.noise.parameter_rw_var_per_s(), layout=self.layout if extended else None)
        self._deviation = (self.layout.columns(deviation.BLOCK_NAME) if self.layout.has(deviation.BLOCK_NAME)
                           else None)
        #: the consider states' indices (ogc: the deviation block), None when every state is estimated
        consider = self.layout.consider_columns()
        self._consider = np.array(consider, dtype=np.intp) if consider else None
        #: the block states a result reports, (index after the nine, name): the estimated ones, not the consider
        self._reported = tuple((k, name) for k, name in enumerate(self.layout.state_names())
                               if N_STATES + k not in consider)
        self._theta_ref = theta  # the start heading: where an "auto" compass offset was captured
        #: the heading error's second order in the reported position covariance (second_order.py): the
        #: nine-state modes (update C's have its block) without update B, whose heading error nothing bounds
        self._second_order = (second_order.HeadingSecondOrder(N_STATES)
                              if config.heading_second_order and not extended and not config.update_b_on else None)
        self._dwell = model.HeadingDwell(math.radians(config.noise.compass_decorrelation_deg))  # ogc
        self._deviation_m2 = config.deviation_second_moments()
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
        #: the newest update B's signed innovation (rad; NaN when B was off or skipped): tune's whiteness
        self.last_innovation_b_rad = math.nan
        self._last_rates = (0.0, 0.0)  # (speed m/s, yaw rate rad/s) of the newest increment (gap bounds)
        self._odo_rate_rad_s = 0.0  # the odometry's corrected mean yaw rate of the previous step (update A's R1)
        self._rejected_run = unobserved.RejectionRun()  # rejected updates A since the last applied one
        #: update C (oga, ogca): its gate and bookkeeping (accel_update.py); its outcome of the newest step
        self._c = (accel_update.UpdateC(self.layout, config.noise, config.gate_c_chi2, config.accel_lever_arm_m,
                                        config.accel_reset_after_s) if config.update_c_on else None)
        self.last_c: tuple[dict[str, str], dict[str, float | None]] = ({}, {})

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
        if len(d) > N_STATES:  # block states: truth - estimate residuals, added (blocks.py)
            self.extra += dx[N_STATES:]

    def _scalar_update(self, u: np.ndarray, s: float, y: float) -> tuple[np.ndarray, np.ndarray]:
        """Update A's or B's Joseph-form scalar update; with consider states their gain rows are zero."""
        if self._consider is None:
            return scalar_update(self.P, u, s, y)
        return scalar_update_consider(self.P, u, s, y, self._consider)

    # -- the step ------------------------------------------------------------------------------
    def advance(self, t_s: float, dt_s: float, d_left_m: float, d_right_m: float,
                dpsi_rad: float | None, compass_heading_rad: float | None, *,
                compass_bearing_deg: float | None = None, compass_t_s: float | None = None,
                accel: Any = None) -> tuple[str, str, float | None, float | None]:
        """One step without building a result: returns (update A, update B, NIS A, NIS B).

        ``compass_bearing_deg`` and ``compass_t_s`` (the reading's bearing and read time) are used by
        ``ogcd`` only (the offset and the reading's age, ``deviation.py``); the other modes ignore them.
        ``accel`` (an :class:`~firmware_bridge.runtime.accel_feed.AccelIncrement` over this interval, or None)
        is update C's (oga, ogca), whose outcome and NIS are then in :attr:`last_c`.
        """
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
        if not self.layout.extended:
            p_prev = self.P
            self.P = self._prop.predict(self.P, inc.kind, model.transition_entries(inc), g_entries, variances)
            if self._second_order is not None:
                self._second_order.predict(p_prev, self._prop.transition(inc.kind), self.P)
        else:
            self.P = self._prop.predict(self.P, inc.kind, model.transition_entries(inc), g_entries, variances,
                                        self.layout.coupling_values(inc))
        upd_a = upd_b = "off"
        nis_a = nis_b = None
        rate = inc.dtheta_odo_rad / dt_s
        rate_change, self._odo_rate_rad_s = rate - self._odo_rate_rad_s, rate  # update A's timing term (model.py)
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
                elif self.layout.extended:  # the same for a P with block states (H1 is zero there)
                    h = np.zeros(self.layout.n_states)
                    h[3], h[4], h[5], h[7], h[8] = h3, h4, h5, h7, h8
                    u = self.P.dot(h)
                    hph = float(h.dot(u))
                    u[[0, 1, 2, 6]] += np.array(c)
                else:
                    h = np.array((0.0, 0.0, 0.0, h3, h4, h5, 0.0, h7, h8))
                    u = self.P.dot(h)
                    hph = float(h.dot(u))
                    u += np.array(c + (0.0, 0.0))[_C_ORDER]
                s = hph + model.r_update_a(inc, noise, rate_change)
                y = inc.dtheta_odo_rad - inc.dpsi_rad
                nis_a = y * y / s
                if nis_a <= cfg.gate_a_chi2:
                    self.P, dx = self._scalar_update(u, s, y)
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
                    self.P[2, 2] += noise.gyro_arw_rad_per_rtsec ** 2 * dt_s + model.delay_var_a(noise, rate_change)
        self.last_innovation_b_rad = math.nan
        if self._b_on:
            if compass_heading_rad is None:
                upd_b = "skipped"
            elif self._deviation is None:
                rotation = inc.dtheta_odo_rad if inc.kind == KIND_ODOMETRY_NO_GYRO else inc.dpsi_rad
                timing = (rotation / dt_s, 0.0 if compass_t_s is None else t_s - compass_t_s)
                upd_b, nis_b = self._update_compass(t_s, dt_s, compass_heading_rad, None, compass_bearing_deg, timing)
            else:
                upd_b, nis_b = self._update_compass(t_s, dt_s, compass_heading_rad,
                                                    self._deviation_row(t_s, dt_s, inc, compass_heading_rad,
                                                                        compass_bearing_deg, compass_t_s))
        if self._c is not None:  # update C, and the velocity carried to the interval's end (accel_update.py)
            carried = None if self._consider is None else self.P[np.ix_(self._consider, self._consider)]
            upd_c, nis_c, self.P, dx = self._c.update(self.P, self.extra, inc, accel, g_entries, variances)
            if carried is not None:
                # ogca's consider states (the deviation, in no row of C): C's steps took them as estimated; their
                # estimate and own covariance are put back (for its scalar updates that is Schmidt's exactly)
                self.P = self.P.copy()
                self.P[np.ix_(self._consider, self._consider)] = carried
                dx = dx.copy()
                dx[self._consider] = 0.0
            self._feedback(dx)
            self.last_c = (upd_c, nis_c)  # "C" (along the track) and "C_lat" (across it)
        return upd_a, upd_b, nis_a, nis_b

    def _deviation_row(self, t_s: float, dt_s: float, inc: Any, heading_rad: float, bearing_deg: float | None,
                       read_t_s: float | None) -> tuple[float, np.ndarray, float, float]:
        """ogcd's update B (deviation.py): innovation, H row, R, and the raw variance the gate uses."""
        cfg = self.config
        noise = cfg.noise
        cols = self._deviation
        assert cols is not None
        block = tuple(self.extra[cols.start - N_STATES:cols.stop - N_STATES].tolist())
        offset = self._compass_offset_rad(heading_rad, bearing_deg)
        rotation = inc.dtheta_odo_rad if inc.kind == KIND_ODOMETRY_NO_GYRO else inc.dpsi_rad
        row = deviation.update_b_row(self.nav.theta_rad, heading_rad, block, offset,
                                     theta_ref_rad=self._theta_ref if cfg.compass_offset_captured else 0.0,
                                     captured=cfg.compass_offset_captured, yaw_rate_rad_s=rotation / dt_s,
                                     age_s=0.0 if read_t_s is None else t_s - read_t_s)
        h = np.zeros(self.layout.n_states)
        h[2] = row.h_theta
        h[cols] = row.h_block
        white = noise.compass_residual_var_rad2
        inflation = max(1.0, 2.0 * noise.compass_residual_correlation_time_s / dt_s)
        return row.innovation_rad, h, white * inflation, white

    def _compass_offset_rad(self, heading_rad: float, bearing_deg: float | None) -> float:
        """The driver's offset: ``theta_C = o - bearing``, from the reading (else the config's)."""
        if bearing_deg is not None and math.isfinite(bearing_deg):
            return wrap_pi(heading_rad + math.radians(bearing_deg))
        return math.radians(self.config.compass_offset_deg)

    def _update_compass(self, t_s: float, dt_s: float, heading_rad: float,
                        deviation_row: tuple[float, np.ndarray, float, float] | None = None,
                        bearing_deg: float | None = None, timing: tuple[float, float] = (0.0, 0.0)
                        ) -> tuple[str, float]:
        cfg = self.config
        if deviation_row is None:
            # ogc: the deviation it does not estimate, correlated while the heading is held (model.py)
            var_raw = model.ogc_compass_var(cfg.noise, self._deviation_m2, self.nav.theta_rad, self._theta_ref,
                                            self._compass_offset_rad(heading_rad, bearing_deg),
                                            cfg.compass_offset_captured, *timing)
            r = model.r_update_b(cfg.noise, dt_s, self._dwell.update(self.nav.theta_rad, dt_s), var_raw)
            y = wrap_pi(self.nav.theta_rad - heading_rad)
            u = self.P[:, 2].copy()
            p22 = float(u[2])
            s = p22 + r
            # gate on one reading's plausibility (raw variance); fuse with the correlation-inflated R
            nis = y * y / (p22 + var_raw)
        else:  # ogcd: H2 has the heading and the deviation columns (deviation.py)
            y, h, r, raw_var = deviation_row
            u = self.P.dot(h)
            hph = float(h.dot(u))
            s = hph + r
            nis = y * y / (hph + raw_var)
        self.last_innovation_b_rad = y
        if nis <= cfg.gate_b_chi2:
            self.P, dx = self._scalar_update(u, s, y)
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
             dpsi_rad: float | None, compass_heading_rad: float | None, *,
             compass_bearing_deg: float | None = None, compass_t_s: float | None = None,
             accel: Any = None) -> StepResult:
        """Advance one tick; ``dpsi_rad`` is the raw gyro integral over the same interval
        (None when stale), ``compass_heading_rad`` theta_C (None when not fresh); the reading's
        bearing and read time serve ``ogcd``, ``accel`` update C (:meth:`advance`)."""
        upd_a, upd_b, nis_a, nis_b = self.advance(t_s, dt_s, d_left_m, d_right_m, dpsi_rad,
                                                  compass_heading_rad, compass_bearing_deg=compass_bearing_deg,
                                                  compass_t_s=compass_t_s, accel=accel)
        return self.result(t_s, *self._outcomes(upd_a, upd_b, nis_a, nis_b))

    def _outcomes(self, upd_a: str, upd_b: str, nis_a: float | None, nis_b: float | None
                  ) -> tuple[dict[str, str], dict[str, float | None]]:
        """The result's ``updates`` and ``nis``: A and B, and C in the modes that have it."""
        if self._c is None:
            return {"A": upd_a, "B": upd_b}, {"A": nis_a, "B": nis_b}
        upd_c, nis_c = self.last_c
        return {"A": upd_a, "B": upd_b, **upd_c}, {"A": nis_a, "B": nis_b, **nis_c}

    @property
    def update_names(self) -> tuple[str, ...]:
        """The keys of a result's ``updates`` and ``nis``: ("A", "B"), and "C", "C_lat" in oga and ogca."""
        return ("A", "B") if self._c is None else ("A", "B", *accel_update.UPDATE_NAMES)

    def step_accounted(self, t_s: float, dt_s: float, d_left_m: float, d_right_m: float,
                       dpsi_rad: float | None, compass_heading_rad: float | None, *,
                       gap_s: float = 0.0, compass_bearing_deg: float | None = None,
                       compass_t_s: float | None = None, accel: Any = None) -> StepResult:
        """:meth:`step` plus the covariance of what was not observed (:mod:`.unobserved`).

        ``gap_s``: seconds before this increment's start that no increment covers (the
        encoder reference was reset): the pose block of the last increment's speed and
        yaw rate over ``gap_s`` is added first. After a rejected update A the block of
        its innovation is added ((|y| - sqrt(gate * S))^2 on the heading, (lever*y)^2
        on the position), and when the gyro is unavailable at the end of a run of
        rejections, the rest of the heading variance that run owes
        (:class:`.unobserved.RejectionRun`). The equations of :meth:`step` (shared with
        the batched filter) are unchanged; this is the bridge's entry point.
        With update C (oga, ogca) a rejected C owes its disagreement beyond the gate squared along the
        track, and after a gap the velocity at the increment's start is uncertain by
        ``accel_velocity_reset_std_m_s`` more (:mod:`.accel_update`).
        """
        noise = self.config.noise
        if gap_s > 0.0:
            self.inflate_pose(unobserved.gap_inflation(gap_s, *self._last_rates))
            if self._c is not None:
                self.P = self._c.after_gap(self.P)
        upd_a, upd_b, nis_a, nis_b = self.advance(t_s, dt_s, d_left_m, d_right_m, dpsi_rad, compass_heading_rad,
                                                  compass_bearing_deg=compass_bearing_deg, compass_t_s=compass_t_s,
                                                  accel=accel)
        if self._c is not None:  # a rejected C (the wheels slipped, the position followed the accelerometer)
            owed_c = self._c.owed_block(self.last_c[0])  # along and across the track
            if owed_c is not None:
                self.inflate_pose(owed_c)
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
        return self.result(t_s, *self._outcomes(upd_a, upd_b, nis_a, nis_b))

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
        """The current parameter estimates and their variances (for Calibration.save); with the
        deviation block (ogcd) its coefficients too."""
        n = self.nav
        d = np.diag(self.P)
        dev = dev_var = None
        if self._deviation is not None and self._consider is None:  # ogcd's learnt deviation (not ogc's prior)
            cols = self._deviation
            dev = tuple(self.extra[cols.start - N_STATES + 1:cols.start - N_STATES + 5].tolist())  # B..E
            dev_var = tuple(float(v) for v in d[cols][1:5])
        return Calibration(n.eps_r, float(d[3]), n.eps_l, float(d[4]), n.b_m, float(d[5]), n.eps_g,
                           float(d[7]), n.bias_g_rad_s, float(d[8]), deviation=dev, deviation_var=dev_var)

    def result(self, t_s: float, updates: Mapping[str, str], nis: Mapping[str, float | None]) -> StepResult:
        n = self.nav
        p = self.P
        rows = p.tolist()
        diag = [rows[i][i] for i in range(N_STATES)]
        valid = (math.isfinite(float(p.sum())) and min(diag) >= 0.0
                 and math.isfinite(n.x_m + n.y_m + n.theta_rad))
        sig = [math.sqrt(abs(v)) if math.isfinite(v) else math.nan for v in diag]
        if self._second_order is None:
            cov = (tuple(rows[0][:3]), tuple(rows[1][:3]), tuple(rows[2][:3]))
        else:  # the position block with the heading error's second order (second_order.py); P itself unchanged
            xx, xy, yy = self._second_order.pose_covariance(p)
            r0, r1 = rows[0], rows[1]
            cov = ((r0[0] + xx, r0[1] + xy, r0[2]), (r1[0] + xy, r1[1] + yy, r1[2]), tuple(rows[2][:3]))
        extra: dict[str, float] = {}
        extra_sigma: dict[str, float] = {}
        if self.layout.extended:
            values = self.extra.tolist()
            for k, name in self._reported:
                v = rows[N_STATES + k][N_STATES + k]
                extra[name] = values[k]
                extra_sigma[name] = math.sqrt(abs(v)) if math.isfinite(v) else math.nan
                valid = valid and v >= 0.0
        return StepResult(t_s, n.x_m, n.y_m, wrap_pi(n.theta_rad), wrap_pi(n.theta_gyro_rad),
                          cov, n.eps_r, n.eps_l, n.b_m, n.eps_g, n.bias_g_rad_s,
                          sig[3], sig[4], sig[5], sig[7], sig[8], dict(updates), dict(nis),
                          self.compass_state, valid, extra, extra_sigma)
