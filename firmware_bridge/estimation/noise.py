"""Noise figures of the IKF, each named with its kind (std or var) and its unit basis.

Where the numbers come from (``/shared/protocols`` notes, seed paper Table 1):

* Gyro (CRS03): no noise figure is documented (a stated gap). The documented
  assumption is the ADXRS150 class, white rate noise 0.05 (deg/s)/sqrt(Hz),
  i.e. an angle random walk of 0.05 deg/sqrt(s) = 8.73e-4 rad/sqrt(s).
* Compass (CMPS03): accuracy about 3-4 deg, resolution 0.1 deg. The accuracy is
  dominated by slowly varying deviation (hard/soft iron, tilt), not white noise,
  so the filter treats it as correlated: see ``compass_correlation_time_s``
  (1 s: chosen with the synthetic Monte Carlo of tests/test_ikf_consistency.py,
  a 2.5 deg hard-iron deviation plus 1 deg white noise, where 1-2 s keep the
  ogc pose NEES inside its 95 % band; it is a tuning, not a datasheet figure).
* Encoders: slip and tread noise, variance proportional to the distance rolled
  (the usual model, Chong & Kleeman); 1e-5 m^2 per metre (3 mm std per metre of
  travel per wheel) is an assumption for rubber tyres on a lab floor.
* Priors of the five calibration parameters: the root-mean-square about zero of
  a uniform spread over the seed paper's Table 1 ranges (which are printed as
  1 + eps)::

      left  encoder 0.9962-1.0004  -> eps_l in [-3.8e-3, 0.4e-3]  rms 2.1e-3
      right encoder 0.9947-1.0010  -> eps_r in [-5.3e-3, 1.0e-3]  rms 2.8e-3
      wheelbase error 0-9 mm                                      rms 5.2 mm (1.5 % of B)
      gyro scale 1.0000-1.0078     -> eps_g in [0, 7.8e-3]        rms 4.5e-3
      gyro bias -0.0004..0.0038 rad/s                             rms 2.1e-3 rad/s

  The gyro scale prior (0.45 %) is tighter than the wheelbase one (b/B about
  1.5 %), as the design note advises: without the compass the turning
  discrepancy is split by these priors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["NoiseConfig"]


@dataclass(frozen=True, slots=True)
class NoiseConfig:
    # -- encoders: variance of each wheel's increment per metre it rolled
    encoder_var_m2_per_m: float = 1.0e-5
    # -- gyro: angle random walk (std of the integrated angle after 1 s of integration)
    gyro_arw_rad_per_rtsec: float = math.radians(0.05)
    # -- compass: total std of one reading (accuracy 3-4 deg) and the time over which
    #    its error stays correlated; each reading's variance is inflated by
    #    2*tau/dt so that tau seconds of readings carry the information of one
    #    independent reading (first-order Gauss-Markov equivalence).
    compass_std_deg: float = 3.5
    compass_correlation_time_s: float = 1.0
    # -- random walks of the calibration parameters (std growth per sqrt(second))
    encoder_scale_rw_std_per_rtsec: float = 1.0e-6
    wheelbase_rw_std_m_per_rtsec: float = 1.0e-6
    gyro_scale_rw_std_per_rtsec: float = 1.0e-6
    gyro_bias_rw_std_rad_s_per_rtsec: float = 2.0e-6
    # -- initial pose uncertainty (the start pose is surveyed, but not perfectly)
    initial_position_std_m: float = 1.0e-3
    initial_heading_std_rad: float = 1.0e-3
    # -- prior std of the calibration parameters when no calibration file is given
    prior_eps_r_std: float = 2.8e-3
    prior_eps_l_std: float = 2.1e-3
    prior_b_std_m: float = 5.2e-3
    prior_eps_g_std: float = 4.5e-3
    prior_bias_g_std_rad_s: float = 2.1e-3

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise ValueError(f"NoiseConfig.{name} must be a finite number >= 0, got {value!r}")

    @property
    def compass_var_rad2(self) -> float:
        """Variance of one compass reading, before the correlation inflation (rad^2)."""
        return math.radians(self.compass_std_deg) ** 2

    def parameter_rw_var_per_s(self) -> tuple[float, float, float, float, float]:
        """Random-walk variance rates of (eps_r, eps_l, b_m, eps_g, bias_g) per second."""
        e = self.encoder_scale_rw_std_per_rtsec ** 2
        return (e, e, self.wheelbase_rw_std_m_per_rtsec ** 2, self.gyro_scale_rw_std_per_rtsec ** 2,
                self.gyro_bias_rw_std_rad_s_per_rtsec ** 2)

    def prior_parameter_var(self) -> tuple[float, float, float, float, float]:
        """Prior variances of (eps_r, eps_l, b_m, eps_g, bias_g)."""
        return (self.prior_eps_r_std ** 2, self.prior_eps_l_std ** 2, self.prior_b_std_m ** 2,
                self.prior_eps_g_std ** 2, self.prior_bias_g_std_rad_s ** 2)
