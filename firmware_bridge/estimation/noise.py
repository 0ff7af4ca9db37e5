"""Noise figures of the IKF, each named with its kind (std or var) and its unit basis.

Where the numbers come from (``/shared/protocols`` notes, seed paper Table 1):

* Gyro (CRS03): no noise figure is documented (a stated gap). The documented
  assumption is the ADXRS150 class, white rate noise of one-sided density 0.05
  (deg/s)/sqrt(Hz), i.e. an angle random walk of 0.05/sqrt(2) = 0.0354 deg/sqrt(s)
  = 6.17e-4 rad/sqrt(s) (the integral of white noise of one-sided density N grows
  by N^2/2 a second; it was taken as 0.05 deg/sqrt(s), twice the variance).
* Compass (CMPS03): accuracy about 3-4 deg, resolution 0.1 deg. The accuracy is
  dominated by slowly varying deviation (hard/soft iron, tilt), not white noise,
  so the filter treats it as correlated: each reading's variance is inflated by
  ``2*tau/dt`` (``compass_correlation_time_s``, below).
* Encoders: the variance of each wheel's increment grows with the distance it
  rolled (slip and tread, Chong & Kleeman). 1e-6 m^2 per metre (1 mm std per
  square-root metre per wheel) is the emulated floor's documented assumption
  (``emulators.world.NonSystematicErrors.typical``); the tick quantisation
  (1/128 mm) adds ~5e-12 m^2 per increment, negligible. (It was 1e-5, ten times
  the world's slip: odometry's NEES then sat at 0.6, far below its band.) Bumps
  (a 0.5 deg heading kick per 50 m) are not in this figure: update A's gate
  catches them, the heading follows the gyro over that interval, the heading
  variance grows by the disagreement beyond the gate squared (a corrupted gyro
  reading is rejected the same way, and then the gyro was the wrong one) and the
  position variance by ``(bump_lever_arm_m * kick)^2`` (the shove no sensor
  sees; ``estimation/unobserved.py``).
* Compass, as ogc sees it (``model.ogc_compass_var``). The emulated CMPS03 error
  is 1 deg of white noise plus a deviation that is a function of the bearing
  (offset plus a one-cycle sinusoid of up to 3 deg, ``emulators.world``), as
  hard/soft iron makes it on a real robot: constant while the robot holds a
  heading, back when it returns to it. ogc does not estimate it, so a reading's
  variance is the white part (``compass_residual_std_deg``) plus what the deviation
  prior (``FilterConfig.compass_deviation_prior_*``, the same ogcd starts from)
  implies relative to the heading where the offset was captured, plus the rotation
  between the reading's instant and the tick; it is inflated by ``2 tau / dt`` with
  ``tau`` the longer of ``compass_correlation_time_s`` (3 s: the turns, where the
  heading moves through the deviation quickly) and the time spent at the present
  heading over all visits (``compass_decorrelation_deg`` wide, up to
  ``compass_dwell_max_s``). Before, ogc took the accuracy (3.5 deg) as noise
  decorrelating in 3 s whatever the robot did: NEES 5.4-6.7 on the UMBmark squares'
  20 s legs, ogc worse than og in position (README, "Consistent on every route").
  ``compass_std_deg`` remains the figure of the failed-compass logic (its
  consistency check and the reset's variance, ikf.py).
* Priors of the five calibration parameters, from the seed paper's Table 1
  (printed as 1 + eps). The filter starts at the nominal values (zero), so the
  prior covariance is the second moment *about zero* of a uniform draw inside
  Table 1: the uniform variance plus the square of its mean on the diagonal, and
  the product of the means off the diagonal (``prior_parameter_cov``)::

      left  encoder 0.9962-1.0004  -> eps_l in [-3.8e-3, 0.4e-3]  mean -1.7e-3  std 1.2e-3
      right encoder 0.9947-1.0010  -> eps_r in [-5.3e-3, 1.0e-3]  mean -2.15e-3 std 1.8e-3
      wheelbase error 0-9 mm                                      mean 4.5 mm   std 2.6 mm
      gyro scale 1.0000-1.0078     -> eps_g in [0, 7.8e-3]        mean 3.9e-3   std 2.25e-3
      gyro bias -0.0004..0.0038 rad/s                             rms 2.1e-3 rad/s, mean taken as 0

  The gyro bias mean is not used: the bridge measures the gyro null at
  standstill before it starts, so the filter sees a residual of unknown sign
  (its variance stays the Table 1 second moment: conservative). The off-diagonal
  terms matter: both encoder scales of Table 1 are mostly below 1, so their
  common mode is larger than two independent zero-mean priors would say, and it
  is the combination no measurement here can reveal. The gyro scale prior
  (0.58 % rms) is tighter than the wheelbase one (b/B about 1.5 %), as the design
  note advises: without the compass the turning discrepancy is split by these.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = ["NoiseConfig"]


@dataclass(frozen=True, slots=True)
class NoiseConfig:
    # -- encoders: variance of each wheel's increment per metre it rolled
    encoder_var_m2_per_m: float = 1.0e-6
    # -- gyro: angle random walk (std of the integrated angle after 1 s of integration). The emulated
    #    CRS03's white rate noise has a one-sided density of 0.05 (deg/s)/sqrt(Hz) (emulators/crs03.py),
    #    whose integral grows by N^2/2 per second: 0.05/sqrt(2) = 0.0354 deg/sqrt(s) (tests/test_tune.py's
    #    truth; measured through the bridge's chain at standstill, 0.1 s increments: 0.032-0.034). One
    #    tick's increment of a first-order low-passed white noise (tau = 1/(2 pi 10 Hz) = 15.9 ms) has the
    #    variance q (dt - tau), 0.84 of q dt: 0.0354 sqrt(0.84) = 0.0325, and consecutive increments
    #    correlate by +tau/2/(dt - tau) = +0.09, so n of them sum to n q dt: the walk over a route is
    #    0.0354, as taken here (q (dt - tau) per tick, without the increments' correlation as a state,
    #    would make every gyro mode's heading overconfident over a route). At standstill, where the gyro
    #    is all of update A's noise, its NIS is 0.84 for that reason; moving, the wheels' part is about
    #    eight times the gyro's (1e-6 m^2/m per wheel over 2 cm a tick). It was
    #    0.05 (the density taken for the walk): twice the variance, which made ogcd's heading and position
    #    conservative (docs/compass-deviation.md)
    gyro_arw_rad_per_rtsec: float = math.radians(0.05 / math.sqrt(2.0))
    # -- gyro vs odometry timing: what is left of the gyro increment's lag behind the odometry's after
    #    runtime/feeds.py's compensation (24.5 ms: the CRS03's documented response read as second order, 22.5
    #    ms, and the ADS1115's mean result age, 2 ms): update A's R1 carries (gyro_lag_std_s * (w_k - w_(k-1)))^2
    #    (model.py). Measured on the emulated chain (z1 regressed on the
    #    true change of rate over each tick, tests/test_update_a_timing.py): means of seeds 401-405 -0.2 to
    #    -0.9 ms on four routes (-0.7 ms on the rectangle without errors), per seed -1.3 to +0.7 ms, RMS
    #    0.5-1.0 ms: 1 ms. Before the feed took 24.5 ms it took 17.9 ms, and the lag left was 6.0-6.7 ms
    gyro_lag_std_s: float = 0.001
    # -- compass: total std of one reading (accuracy 3-4 deg) and the time over which
    #    its error stays correlated; each reading's variance is inflated by
    #    2*tau/dt so that tau seconds of readings carry the information of one
    #    independent reading (first-order Gauss-Markov equivalence).
    compass_std_deg: float = 3.5
    compass_correlation_time_s: float = 3.0
    # -- ogc: the deviation stays while the heading stays: readings within this heading change of the
    #    first one count as correlated for as long as the robot holds it (up to the max; see the docstring)
    compass_decorrelation_deg: float = 45.0
    compass_dwell_max_s: float = 60.0
    # -- compass in mode ogcd, whose states carry the deviation: what is left of a reading's error is the
    #    module's own noise (the emulated CMPS03: 1 deg white, plus the 0.1 deg word; each 10 Hz read is a
    #    new sample), inflated for the time over which it stays correlated (as above; 0: white. A real
    #    module's residual may be correlated, tilt or local fields: with 0.2 s the emulated ogcd's NEES on
    #    the figure-eight fell to 1.6 (band [2.02, 4.17]), so it is 0 here; raise it if NIS B sits high).
    #    The module updates every compass_update_period_s
    #    on its own clock (CMPS03: 10 Hz; Rev14 scans faster): the latency state's prior is uniform in
    #    [0, period], and it walks as the two clocks drift apart (1 ms/sqrt(s): 100 ppm is 0.1 ms/s)
    compass_residual_std_deg: float = 1.0
    compass_residual_correlation_time_s: float = 0.0
    compass_update_period_s: float = 0.1
    compass_lag_rw_std_s_per_rtsec: float = 1.0e-3
    # -- the deviation coefficients and the offset error are random constants with a tiny random walk
    #    (a payload change moves them; not modelled further)
    compass_deviation_rw_std_rad_per_rtsec: float = 1.0e-6
    # -- a bump (update A rejected) turns the robot about a contact point up to this far from the
    #    centre: the centre moves by up to lever * heading kick (half the P2DX wheelbase: a wheel
    #    catching an edge); see estimation/unobserved.py
    bump_lever_arm_m: float = 0.357 / 2.0
    # -- random walks of the calibration parameters (std growth per sqrt(second))
    encoder_scale_rw_std_per_rtsec: float = 1.0e-6
    wheelbase_rw_std_m_per_rtsec: float = 1.0e-6
    gyro_scale_rw_std_per_rtsec: float = 1.0e-6
    gyro_bias_rw_std_rad_s_per_rtsec: float = 2.0e-6
    # -- initial pose uncertainty (the start pose is surveyed, but not perfectly)
    initial_position_std_m: float = 1.0e-3
    initial_heading_std_rad: float = 1.0e-3
    # -- prior of the calibration parameters when no calibration file is given: Table 1 as a
    #    uniform draw, std (width / sqrt(12)) and mean; the filter starts at zero, see the docstring
    prior_eps_r_std: float = 6.3e-3 / math.sqrt(12.0)
    prior_eps_l_std: float = 4.2e-3 / math.sqrt(12.0)
    prior_b_std_m: float = 9.0e-3 / math.sqrt(12.0)
    prior_eps_g_std: float = 7.8e-3 / math.sqrt(12.0)
    prior_bias_g_std_rad_s: float = 2.1e-3
    prior_eps_r_mean: float = -2.15e-3
    prior_eps_l_mean: float = -1.7e-3
    prior_b_mean_m: float = 4.5e-3
    prior_eps_g_mean: float = 3.9e-3
    prior_bias_g_mean_rad_s: float = 0.0
    # -- accelerometer, modes oga and ogca (estimation/accel_update.py, docs/update-c.md): each channel's
    #    white specific-force noise as a velocity random walk (std of its integral after 1 s): the ADXL345's
    #    0.75 LSB rms at 100 Hz (2.9 mg, data sheet) and 0.05 m/s^2 rms of vibration while driving
    #    (assumption, as the emulated rig's), sqrt(0.0287^2 + 0.05^2) * sqrt(0.01 s)
    accel_vrw_m_s_per_rtsec: float = 5.8e-3
    #    the bias (0 g offset, "tens of mg per axis", plus g sin(tilt)): prior std and a slow random walk
    accel_prior_bias_std_m_s2: float = 0.3
    accel_bias_rw_std_m_s2_per_rtsec: float = 1.0e-4
    #    the velocity at the start (the robot may start moving) and after a tick without the accelerometer
    accel_prior_velocity_std_m_s: float = 0.05
    accel_velocity_reset_std_m_s: float = 0.05
    #    the sample instants after the feed's mean-lateness correction (half a period): the part's own
    #    filter delay is not in the data sheet; up to one output data period at 100 Hz (assumption)
    accel_delay_std_s: float = 0.01
    #    a channel of update C is gated only once its bias is known this well (before, every interval is
    #    fused): a bias learnt 3 sigma off in the first few intervals (its velocity and bias are then
    #    nearly one unknown) made the innovations persistently large, and a gated channel would follow
    #    its own runaway velocity (3 cm across the track in 1 s on one of 20 emulated starts)
    accel_gate_bias_std_m_s2: float = 0.005
    #    the floor's slip episodes (docs/update-c.md, "Slip as a state"): the fraction of the encoders'
    #    translation the robot does not make, a Gauss-Markov process in wheel travel with this stationary
    #    std and correlation length; 0 (today's floor, the default): no such state, the wheels' slip is the
    #    white encoder_var_m2_per_m alone
    accel_slip_std: float = 0.0
    accel_slip_length_m: float = 0.25
    #    the held (switching) slip model instead (docs/update-c.md, "Slip episodes as held steps"): episodes
    #    start at this rate per metre of wheel travel between episodes (0: not this model), each a loss held
    #    for accel_slip_length_m of travel (then its length, not a correlation length), drawn from
    #    N(loss_mean, loss_std^2); the emulated slippery floor's: 0.2, 0.25 m, 0.05, 0.025 (simulate tells them)
    accel_slip_rate_per_m: float = 0.0
    accel_slip_loss_mean: float = 0.0
    accel_slip_loss_std: float = 0.0

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            problem = figure_problem(name, getattr(self, name))
            if problem is not None:
                raise ValueError(f"NoiseConfig.{name} {problem}")
        if self.accel_slip_rate_per_m > 0.0 and self.accel_slip_std > 0.0:
            raise ValueError("NoiseConfig.accel_slip_rate_per_m and accel_slip_std are two models of the floor's "
                             "slip (held episodes, Gauss-Markov): set one of them, not both")
        if self.accel_slip_rate_per_m * self.accel_slip_length_m >= 1.0:
            raise ValueError(f"NoiseConfig.accel_slip_rate_per_m x accel_slip_length_m must be < 1, got "
                             f"{self.accel_slip_rate_per_m:g} x {self.accel_slip_length_m:g} (the held slip model's "
                             f"episodes are apart: their mean gap, 1 / rate, longer than one episode)")
        if self.accel_slip_rate_per_m > 0.0 and not self.accel_slip_loss_std > 0.0:
            raise ValueError("NoiseConfig.accel_slip_loss_std must be > 0 with accel_slip_rate_per_m > 0 (the held "
                             "slip model's episodes need a spread of their loss)")

    @property
    def compass_var_rad2(self) -> float:
        """Variance of one compass reading, before the correlation inflation (rad^2)."""
        return math.radians(self.compass_std_deg) ** 2

    @property
    def compass_residual_var_rad2(self) -> float:
        """ogcd: variance of one reading once the deviation is modelled, before the inflation (rad^2)."""
        return math.radians(self.compass_residual_std_deg) ** 2

    def parameter_rw_var_per_s(self) -> tuple[float, float, float, float, float]:
        """Random-walk variance rates of (eps_r, eps_l, b_m, eps_g, bias_g) per second."""
        e = self.encoder_scale_rw_std_per_rtsec ** 2
        return (e, e, self.wheelbase_rw_std_m_per_rtsec ** 2, self.gyro_scale_rw_std_per_rtsec ** 2,
                self.gyro_bias_rw_std_rad_s_per_rtsec ** 2)

    def prior_parameter_mean(self) -> tuple[float, float, float, float, float]:
        """Means of (eps_r, eps_l, b_m, eps_g, bias_g) under the prior (the filter starts at 0)."""
        return (self.prior_eps_r_mean, self.prior_eps_l_mean, self.prior_b_mean_m, self.prior_eps_g_mean,
                self.prior_bias_g_mean_rad_s)

    def prior_parameter_var(self) -> tuple[float, float, float, float, float]:
        """Second moments about zero of (eps_r, eps_l, b_m, eps_g, bias_g): std^2 + mean^2."""
        stds = (self.prior_eps_r_std, self.prior_eps_l_std, self.prior_b_std_m, self.prior_eps_g_std,
                self.prior_bias_g_std_rad_s)
        return tuple(s_ * s_ + m * m for s_, m in zip(stds, self.prior_parameter_mean()))  # type: ignore[return-value]

    def prior_parameter_cov(self) -> list[list[float]]:
        """5x5 second-moment matrix about zero: diag(std^2) + mean mean^T (the start estimate is 0)."""
        mean = self.prior_parameter_mean()
        var = self.prior_parameter_var()
        return [[var[i] if i == j else mean[i] * mean[j] for j in range(5)] for i in range(5)]


#: figures that divide or that a state block needs non-zero: a length of 0, a period of 0 are not "off"
STRICTLY_POSITIVE_FIGURES = frozenset({"accel_slip_length_m", "compass_update_period_s",
                                       "compass_residual_std_deg"})  # the standstill offset prior is a multiple of it


def figure_problem(name: str, value: object) -> str | None:
    """What is wrong with ``value`` as the noise figure ``name`` (None: nothing): finite; >= 0 unless a
    mean; > 0 for :data:`STRICTLY_POSITIVE_FIGURES`. The config's ``[filter] noise`` is checked with it."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return f"must be a finite number, got {value!r}"
    if name in STRICTLY_POSITIVE_FIGURES and not value > 0:
        return f"must be > 0, got {value!r}"
    if value < 0 and not name.endswith(("_mean", "_mean_m", "_mean_rad_s")):
        return f"must be >= 0 (only a mean may be negative), got {value!r}"
    return None


def figures_problem(figures: Mapping[str, float]) -> str | None:
    """What is wrong with a set of ``[filter] noise`` figures taken together (None: nothing), in the words of
    :class:`NoiseConfig`'s checks without its class name: each figure, then how they go together (one model
    of the floor's slip, the held model's spread and spacing)."""
    try:
        NoiseConfig(**figures)
    except ValueError as exc:
        return str(exc).removeprefix("NoiseConfig.")
    return None
