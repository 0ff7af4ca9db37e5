"""Linearised error model of one step: F, Q, H1, H2 and the measurement noises.

Pure functions of the corrected increments (:class:`nav.Increments`). Notation:
``sR, sL`` corrected wheel increments, ``dS = (sR + sL)/2``, ``B`` = B_hat,
``a`` the midpoint heading, ``c = cos a``, ``s = sin a``, ``dpsi`` the corrected
gyro increment, ``dt`` the step. Error state order: see ``state.py``.

Odometry heading (kind 0), midpoint integration. To first order the corrected
increments carry the residuals ``d(sR) = deps_R*sR``, ``d(sL) = deps_L*sL``,
``d(dth) = (deps_R*sR - deps_L*sL)/B + (sR - sL)*db/B^2`` (1/B_hat = 1/(B - db)),
and the midpoint angle carries ``dtheta + d(dth)/2``; hence::

    dx'  = dx + d(dS)*c - dS*s*(dtheta + d(dth)/2)
    dy'  = dy + d(dS)*s + dS*c*(dtheta + d(dth)/2)
    dth' = dtheta + d(dth)
    dthG'= dthG + deps_G*dpsi + dbias_G*dt

    F = I +
        row 0: col 2 -dS*s,  col 3 sR*c/2 - dS*s*sR/(2B),  col 4 sL*c/2 + dS*s*sL/(2B),
               col 5 -dS*s*(sR-sL)/(2B^2)
        row 1: col 2  dS*c,  col 3 sR*s/2 + dS*c*sR/(2B),  col 4 sL*s/2 - dS*c*sL/(2B),
               col 5  dS*c*(sR-sL)/(2B^2)
        row 2: col 3 sR/B,   col 4 -sL/B,   col 5 (sR-sL)/B^2
        row 6: col 7 dpsi,   col 8 dt

Gyro missing (kind 1): theta_G follows odometry, so row 6 copies row 2's
parameter entries (cols 3, 4, 5) instead of (7, 8).

Gyro heading (kind 2, gyrodometry): ``d(dth) = deps_G*dpsi + dbias_G*dt``::

        row 0: col 2 -dS*s, col 3 sR*c/2, col 4 sL*c/2, col 7 -dS*s*dpsi/2, col 8 -dS*s*dt/2
        row 1: col 2  dS*c, col 3 sR*s/2, col 4 sL*s/2, col 7  dS*c*dpsi/2, col 8  dS*c*dt/2
        row 2: col 7 dpsi, col 8 dt;   row 6: col 7 dpsi, col 8 dt

Process noise ``Q = G diag(vR, vL, vg) G^T + diag(q_params)*dt`` with three
noise inputs: wheel increment noises (var ``k_e*|s_i|``) and the gyro angle
noise (var ``arw^2*dt``). G's columns are the derivatives of the error with
respect to each noise (for a wheel, F's column 3/4 divided by s_i).

Measurement A (odometry vs gyro, same interval)::

    z1 = dth_O - dpsi,  H1 = [0, 0, 0, sR/B, -sL/B, (sR-sL)/B^2, 0, -dth_O, -dt]
    R1 = k_e*(|sR| + |sL|)/B^2 + arw^2*dt + (sigma_tau * (w_k - w_(k-1)))^2,   w_k = dth_O,k / dt_k

The last term of R1 is the two increments' relative timing. The gyro's rotation
reaches the bridge late (the CRS03's output filter, the ADC's result age); the
gyro feed integrates each sample at its read time minus their mean (24.5 ms,
runtime/feeds.py), and what that leaves, ``tau`` (mean about 0, std ``sigma_tau``,
``NoiseConfig.gyro_lag_std_s``), makes the gyro increment cover ``[t0 - tau, t1 -
tau]`` of the odometry's ``[t0, t1]``: it misses ``tau * (w(t1) - w(t0))``, nothing
at a constant rate, most at a turn's start and end, where the rate changes by 10
deg/s per 0.1 s tick (the controller's 100 deg/s^2). ``w(t1) - w(t0)`` is taken
from the odometry's mean rates of this step and the one before (causal; over a ramp
of several ticks the same). The mean of the lag belongs in the feed, not in R1:
with the feed at 17.9 ms the emulated chain's gyro lagged by 6.3 ms, a
deterministic error of one sign at every turn's start and the other at its end,
which as noise in R1 cancels over a turn only where the gain is the same at both
ends: the gyro bias learnt from the turns carried the difference with the sign of
the turns (mean pulls -1.2 sigma on umbmark-cw, +0.7 on umbmark-ccw, normalized RMS
1.5-1.8; taken out of z1 from the consecutive mean rates, half a tick late, a pull
of its own was left: tests/test_update_a_timing.py). The term is no input of the
prediction (the odometry's pose does not see it; in theta_G the lag telescopes to
``tau * w``, bounded), so it adds nothing to C below, and ``H1 C = 0`` still holds.

H1 is evaluated at the odometry's own (corrected) increments ``sR, sL``, and its
gyro-scale entry at the odometry's rotation ``dth_O = (sR - sL)/B``, not at the gyro's
``dpsi``: the noise of z1 must not sit in H1 (errors in variables). The wheel noise
is slip, a difference between what the wheels rolled (the encoders count it
exactly, to a tick) and how the robot moved; the gyro senses the motion, slip
included, plus its own noise. So z1 = dth_O - dpsi carries the slip and the gyro's
noise with a minus sign, and a rotation taken from the gyro carries them with a plus
sign: E[h z1] = -(var(slip rotation) + var(gyro increment)) / B in the wheelbase
column, and the same in the gyro scale's. On a straight leg the true rotation is
the steering's few tenths of a degree per second, of the order of that noise, so
every metre pushed b_hat - B eps_G_hat down: 7 mm of wheelbase, the wrong way,
over the 20 s first leg of a UMBmark square (umbmark-ccw, seed 403; with the
odometry's rotation 0.5 mm; the turn that followed was rejected by update A's gate
for a second and left 1.6 deg of heading error). The odometry's rotation carries
neither noise (the tick quantisation aside), and at the noise-free truth both are
the same.

The same wheel and gyro noises of this step drive the prediction (through G)
and sit in z1, so the state and the measurement noise are correlated::

    C = cov(x_k, v_k) = G diag(vR, vL, vg) g_z^T,   g_z = dz1/d(noise) = [1/B, -1/B, -1]

(nonzero in rows 0, 1, 2, 6). Then ``K = (P H^T + C)/S``; ``S`` is unchanged
because ``H1 C = 0`` (H1 is zero in rows 0, 1, 2, 6). Ignoring C leaves the
heading random walk of the slip noise uncorrected although z1 measures it
(the gyro saw the true rotation), and made og's NEES sit at the band's lower edge.

Measurement B (fused heading vs compass), mode ogc::

    z2 = wrap(theta_hat - theta_C),  H2 = e_2,
    R2 = var_C * max(1, 2*tau/dt),   tau = max(tau_c, min(dwell, dwell_max))      (correlated error, noise.py)
    var_C = sigma_r^2 + E[a^2] + sum_k E[c_k^2] (phi_k(psi) - phi_k(psi0))^2       (deviation.noise_variance)
            + omega^2 ((t - t_read + T/2)^2 + T^2/12)             (the reading is older than the tick)

``var_C`` is the deviation the compass carries and ogc does not estimate, from the
same prior ogcd starts from (ogcd estimates it: deviation.py); ``dwell`` is how long
the robot has been within ``compass_decorrelation_deg`` / 2 of its present heading,
over all its visits: the deviation is a function of the heading, so it stays while the
heading stays and comes back with it (HeadingDwell).
"""

from __future__ import annotations

import math

import numpy as np

from . import deviation
from .nav import KIND_GYRO_HEADING, KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO, Increments
from .noise import NoiseConfig
from .state import N_STATES, PARAMETER_STATES

__all__ = ["F_PATTERN", "G_PATTERN", "PARAM_ROWS", "transition_entries", "noise_entries",
           "noise_variances", "transition_matrix", "noise_matrix", "process_noise",
           "h_update_a", "h_update_a_entries", "cross_covariance_a", "z_update_a", "r_update_a", "delay_var_a",
           "h_update_b", "r_update_b",
           "compass_inflation", "ogc_compass_var", "HeadingDwell"]

#: (row, col) of F's non-identity entries, per kind, in the order transition_entries returns them
F_PATTERN: dict[int, tuple[tuple[int, int], ...]] = {
    KIND_ODOMETRY: ((0, 2), (0, 3), (0, 4), (0, 5), (1, 2), (1, 3), (1, 4), (1, 5),
                    (2, 3), (2, 4), (2, 5), (6, 7), (6, 8)),
    KIND_ODOMETRY_NO_GYRO: ((0, 2), (0, 3), (0, 4), (0, 5), (1, 2), (1, 3), (1, 4), (1, 5),
                            (2, 3), (2, 4), (2, 5), (6, 3), (6, 4), (6, 5)),
    KIND_GYRO_HEADING: ((0, 2), (0, 3), (0, 4), (0, 7), (0, 8), (1, 2), (1, 3), (1, 4), (1, 7), (1, 8),
                        (2, 7), (2, 8), (6, 7), (6, 8)),
}
#: (row, noise input) of G's entries; noise inputs 0 = right wheel, 1 = left wheel, 2 = gyro
G_PATTERN: dict[int, tuple[tuple[int, int], ...]] = {
    KIND_ODOMETRY: ((0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1), (6, 2)),
    KIND_ODOMETRY_NO_GYRO: ((0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1), (6, 0), (6, 1)),
    KIND_GYRO_HEADING: ((0, 0), (0, 1), (1, 0), (1, 1), (0, 2), (1, 2), (2, 2), (6, 2)),
}
#: rows of the five calibration parameters (random walks): (3, 4, 5, 7, 8), named in state.py
PARAM_ROWS: tuple[int, ...] = tuple(int(s) for s in PARAMETER_STATES)


def transition_entries(inc: Increments) -> tuple[float, ...]:
    """F's non-identity entries in ``F_PATTERN[inc.kind]`` order (see module docstring)."""
    sr, sl, ds, b = inc.ds_r_m, inc.ds_l_m, inc.ds_m, inc.wheelbase_m
    c = math.cos(inc.heading_mid_rad)
    s = math.sin(inc.heading_mid_rad)
    dsc = ds * c
    dss = ds * s
    if inc.kind == KIND_GYRO_HEADING:
        hp = 0.5 * inc.dpsi_rad
        ht = 0.5 * inc.dt_s
        return (-dss, 0.5 * sr * c, 0.5 * sl * c, -dss * hp, -dss * ht,
                dsc, 0.5 * sr * s, 0.5 * sl * s, dsc * hp, dsc * ht,
                inc.dpsi_rad, inc.dt_s, inc.dpsi_rad, inc.dt_s)
    half_b = 0.5 / b
    r3 = sr / b
    r4 = -sl / b
    r5 = (sr - sl) / (b * b)
    head = (-dss, 0.5 * sr * c - dss * sr * half_b, 0.5 * sl * c + dss * sl * half_b, -0.5 * dss * r5,
            dsc, 0.5 * sr * s + dsc * sr * half_b, 0.5 * sl * s - dsc * sl * half_b, 0.5 * dsc * r5,
            r3, r4, r5)
    if inc.kind == KIND_ODOMETRY_NO_GYRO:
        return head + (r3, r4, r5)
    return head + (inc.dpsi_rad, inc.dt_s)


def noise_entries(inc: Increments) -> tuple[float, ...]:
    """G's entries (unit noise inputs) in ``G_PATTERN[inc.kind]`` order."""
    c = math.cos(inc.heading_mid_rad)
    s = math.sin(inc.heading_mid_rad)
    if inc.kind == KIND_GYRO_HEADING:
        ds = inc.ds_m
        return (0.5 * c, 0.5 * c, 0.5 * s, 0.5 * s, -0.5 * ds * s, 0.5 * ds * c, 1.0, 1.0)
    inv_b = 1.0 / inc.wheelbase_m
    k = 0.5 * inc.ds_m * inv_b
    head = (0.5 * c - k * s, 0.5 * c + k * s, 0.5 * s + k * c, 0.5 * s - k * c, inv_b, -inv_b)
    if inc.kind == KIND_ODOMETRY_NO_GYRO:
        return head + (inv_b, -inv_b)
    return head + (1.0,)


def noise_variances(inc: Increments, noise: NoiseConfig) -> tuple[float, float, float]:
    """Variances of the three noise inputs over this step: (right wheel, left wheel, gyro)."""
    vg = 0.0 if inc.kind == KIND_ODOMETRY_NO_GYRO else noise.gyro_arw_rad_per_rtsec ** 2 * inc.dt_s
    return (noise.encoder_var_m2_per_m * abs(inc.ds_r_m), noise.encoder_var_m2_per_m * abs(inc.ds_l_m), vg)


def transition_matrix(inc: Increments) -> np.ndarray:
    """Dense 9x9 F of this step."""
    f = np.eye(N_STATES)
    for (r, c), v in zip(F_PATTERN[inc.kind], transition_entries(inc)):
        f[r, c] = v
    return f


def noise_matrix(inc: Increments) -> np.ndarray:
    """Dense 9x3 G of this step."""
    g = np.zeros((N_STATES, 3))
    for (r, c), v in zip(G_PATTERN[inc.kind], noise_entries(inc)):
        g[r, c] = v
    return g


def process_noise(inc: Increments, noise: NoiseConfig) -> np.ndarray:
    """Dense 9x9 Q = G diag(v) G^T + parameter random walks * dt."""
    g = noise_matrix(inc)
    q = g @ np.diag(noise_variances(inc, noise)) @ g.T
    for r, rate in zip(PARAM_ROWS, noise.parameter_rw_var_per_s()):
        q[r, r] += rate * inc.dt_s
    return q


def h_update_a_entries(inc: Increments) -> tuple[float, float, float, float, float]:
    """H1's entries in columns (3, 4, 5, 7, 8), at the odometry's corrected increments (module docstring):
    ``sR/B, -sL/B, dth_O/B, -dth_O, -dt`` with ``dth_O = (sR - sL)/B``.

    Standstill (both encoders report exactly zero): the true rotation is zero, so
    H1 = [0, ..., 0, -dt]: the gyro output is bias (plus noise) and observes it directly.
    """
    if inc.ds_r_m == 0.0 and inc.ds_l_m == 0.0:
        return (0.0, 0.0, 0.0, 0.0, -inc.dt_s)
    b = inc.wheelbase_m
    dth = inc.dtheta_odo_rad
    return (inc.ds_r_m / b, -inc.ds_l_m / b, dth / b, -dth, -inc.dt_s)


def h_update_a(inc: Increments) -> np.ndarray:
    """H1 as a 9-vector."""
    h = np.zeros(N_STATES)
    h[3], h[4], h[5], h[7], h[8] = h_update_a_entries(inc)
    return h


def cross_covariance_a(inc: Increments, noise: NoiseConfig, g: tuple[float, ...] | None = None,
                       variances: tuple[float, float, float] | None = None) -> tuple[float, float, float, float]:
    """Rows (0, 1, 2, 6) of C = cov(x_k, v_k) for update A (kind 0: heading from odometry).

    ``g`` and ``variances`` may be passed when already computed (noise_entries, noise_variances).
    """
    if inc.kind != KIND_ODOMETRY:
        raise ValueError("update A needs the gyro increment (kind 0)")
    vr, vl, vg = noise_variances(inc, noise) if variances is None else variances
    if g is None:
        g = noise_entries(inc)  # (0,R) (0,L) (1,R) (1,L) (2,R) (2,L) (6,g)
    inv_b = 1.0 / inc.wheelbase_m
    wr = vr * inv_b
    wl = -vl * inv_b
    return (g[0] * wr + g[1] * wl, g[2] * wr + g[3] * wl, g[4] * wr + g[5] * wl, -vg * g[6])


def z_update_a(inc: Increments) -> float:
    """z1 = dth_O - dpsi (rad)."""
    return inc.dtheta_odo_rad - inc.dpsi_rad


def delay_var_a(noise: NoiseConfig, rate_change_rad_s: float) -> float:
    """The relative timing's part of R1 (rad^2): ``(sigma_tau * (w_k - w_(k-1)))^2`` (module docstring)."""
    d = noise.gyro_lag_std_s * rate_change_rad_s
    return d * d


def r_update_a(inc: Increments, noise: NoiseConfig, rate_change_rad_s: float = 0.0) -> float:
    """R1: odometry rotation increment noise plus gyro increment noise plus the relative timing's
    (rad^2); ``rate_change_rad_s`` is ``w_k - w_(k-1)``, the odometry's mean yaw rate of this step less
    the previous step's (module docstring)."""
    b = inc.wheelbase_m
    return (noise.encoder_var_m2_per_m * (abs(inc.ds_r_m) + abs(inc.ds_l_m)) / (b * b)
            + noise.gyro_arw_rad_per_rtsec ** 2 * inc.dt_s + delay_var_a(noise, rate_change_rad_s))


def h_update_b() -> np.ndarray:
    """H2 = e_2 as a 9-vector."""
    h = np.zeros(N_STATES)
    h[2] = 1.0
    return h


def ogc_compass_var(noise: NoiseConfig, second_moments: tuple[float, ...], theta_rad: float, theta_ref_rad: float,
                    offset_rad: float, captured: bool = True, yaw_rate_rad_s: float = 0.0, age_s: float = 0.0) -> float:
    """ogc: one reading's variance, ``sigma_r^2`` plus the deviation ogc does not estimate, at the bearing of
    the heading ``theta_rad`` (``psi = o - (theta - theta_ref)`` captured, ``o - theta`` configured), plus the
    rotation between the reading's instant and the tick's, which ogc takes as one: the reading is
    ``age_s`` (t - t_read) plus its age in the module (uniform in [0, T_update]) old, so
    ``omega^2 ((age + T/2)^2 + T^2/12)``."""
    psi0 = offset_rad  # the bearing where the offset was taken (the deviation is zero-mean under the prior)
    psi = psi0 - (theta_rad - theta_ref_rad) if captured else psi0 - theta_rad
    period = noise.compass_update_period_s
    mean_age = age_s + 0.5 * period
    timing = yaw_rate_rad_s * yaw_rate_rad_s * (mean_age * mean_age + period * period / 12.0)
    return (noise.compass_residual_var_rad2 + deviation.noise_variance(second_moments, psi, psi0, captured=captured)
            + timing)


class HeadingDwell:
    """How long the robot has been at its present heading, over all its visits (ogc's compass correlation:
    the deviation is a function of the heading, so readings at a heading already seen repeat its error).

    A histogram of headings in fine bins (``limit_rad / WINDOW`` wide); each reading adds the step's ``dt``
    to its bin, and the dwell is the sum over the ``WINDOW`` bins centred on it (a window ``limit_rad``
    wide, so no heading sits on an edge). ``limit_rad`` 0: always 0 (the correlation time alone).
    """

    WINDOW = 9
    __slots__ = ("limit_rad", "bins", "_fine_rad")

    def __init__(self, limit_rad: float) -> None:
        self.limit_rad = limit_rad
        self._fine_rad = limit_rad / self.WINDOW if limit_rad > 0.0 else 0.0
        n = max(self.WINDOW, math.ceil(2.0 * math.pi / self._fine_rad - 1e-9)) if limit_rad > 0.0 else 1
        self.bins = [0.0] * n

    def index(self, theta_rad: float) -> int:
        return int((theta_rad % (2.0 * math.pi)) // self._fine_rad) % len(self.bins)

    def update(self, theta_rad: float, dt_s: float) -> float:
        """Add ``dt_s`` at the heading ``theta_rad``; the time spent within the window around it."""
        if self.limit_rad <= 0.0:
            return 0.0
        bins = self.bins
        n = len(bins)
        k = self.index(theta_rad)
        bins[k] += dt_s
        start = k - self.WINDOW // 2
        if 0 <= start and start + self.WINDOW <= n:  # the window inside the histogram: one slice, same order
            return sum(bins[start:start + self.WINDOW])
        return sum(bins[(start + j) % n] for j in range(self.WINDOW))


def compass_inflation(noise: NoiseConfig, dt_s: float, dwell_s: float = 0.0) -> float:
    """``max(1, 2 tau / dt)`` with ``tau`` the correlation time, or the time the heading has been held
    (``dwell_s``, up to ``compass_dwell_max_s``) when that is longer (noise.py)."""
    if not dt_s > 0.0:
        return 1.0
    tau = max(noise.compass_correlation_time_s, min(dwell_s, noise.compass_dwell_max_s))
    return max(1.0, 2.0 * tau / dt_s)


def r_update_b(noise: NoiseConfig, dt_s: float, dwell_s: float = 0.0, var_raw: float | None = None) -> float:
    """R2 (rad^2): one reading's variance (``var_raw``; default the compass accuracy) inflated for its
    correlation (:func:`compass_inflation`)."""
    var = noise.compass_var_rad2 if var_raw is None else var_raw
    return var * compass_inflation(noise, dt_s, dwell_s)
