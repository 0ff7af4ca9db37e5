"""Covariance for what the filter knows it did not observe: a rejected update A, an encoder gap.

The error model (model.py) propagates the noise of the sensors it fuses. Two
events leave an error that no fused sensor carries, and the filter knows when
they happen; each adds a 3x3 pose block (x, y, theta: m^2, m rad, rad^2) to P
through :meth:`IndirectKalmanFilter.inflate_pose`, so the covariance covers the
error instead of the NEES reporting it later::

    rejected update A (|z1| beyond the gate: the encoders and the gyro disagree by y)
        the heading followed the gyro over the interval. After a bump that is right
        (the gyro saw the kick, the encoders did not); after a gyro reading the bus
        corrupted (an I2C bit flip in the ADC's conversion register: no checksum, and
        a flipped low bit stays inside the rails, so no health check trips) it is the
        gyro that is wrong by y. One tick cannot tell the two apart (both are a lone
        rejection between applied ones), so the heading's error is up to |y| either way.
        Up to the gate, sqrt(chi2_A * S_A), the disagreement is what the model's own noise
        explains (had it been fused, the fused variance would cover it: the few marginal
        rejections at turn starts); what lies beyond is owed:
            var(theta) += (|y| - sqrt(chi2_A * S_A))^2
        (independent glitches of random sign add as their squares: the soak's 5 h and
        10 h heading NEES of 57 were a 3 s window of corrupted ADC reads whose 0.1-1 deg
        errors the heading followed while P grew by the gyro's noise alone). If the
        gyro's health check trips during the run of rejections (no applied update A
        in between; the gyro found stale, stuck or saturated), the run was the fault's:
        the gyro was stuck at a rate or pinned before the check caught it, and the
        errors of one faulty gyro add up (one sign), so the run owes their sum squared,
        not the sum of squares (:class:`RejectionRun`):
            var(theta) += (y_1 + ... + y_k)^2 - what the run already added
        a bump that turned the robot by y about a contact point up to a lever arm
        r from the centre (r = bump_lever_arm_m, half the wheelbase: a wheel
        catching an edge) moved the centre by up to r*|y| in an unknown direction:
            var(x) += (r*y)^2,  var(y) += (r*y)^2

    encoder gap of T seconds (the reference was reset after a lost link, so the
    motion made meanwhile never reaches an increment)
        the robot kept its last velocity (v, omega: the last fused increment) for
        anything between 0 and T seconds (the P2OS watchdog stops it 2 s after the
        last command), so each pose component is off by up to v*T / omega*T:
            var(x) += (v*T)^2,  var(y) += (v*T)^2,  var(theta) += (omega*T)^2

Both are bounds used as variances: conservative, never optimistic.
"""

from __future__ import annotations

import math

__all__ = ["rejected_a_inflation", "gap_inflation", "RejectionRun"]

PoseBlock = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


def _diag(pos_var_m2: float, heading_var_rad2: float) -> PoseBlock:
    return ((pos_var_m2, 0.0, 0.0), (0.0, pos_var_m2, 0.0), (0.0, 0.0, heading_var_rad2))


def rejected_a_inflation(innovation_rad: float, lever_arm_m: float, heading_var_rad2: float = 0.0) -> PoseBlock:
    """The pose block after update A was rejected with innovation ``y`` (rad).

    ``heading_var_rad2``: what the heading is owed (:meth:`RejectionRun.rejected`: the excess squared;
    :meth:`RejectionRun.gyro_lost`: the rest of a faulty gyro's run).
    """
    if not (math.isfinite(innovation_rad) and math.isfinite(lever_arm_m) and lever_arm_m >= 0.0
            and math.isfinite(heading_var_rad2) and heading_var_rad2 >= 0.0):
        raise ValueError(f"need a finite innovation, a lever arm >= 0 and a heading variance >= 0, got "
                         f"{innovation_rad!r}, {lever_arm_m!r}, {heading_var_rad2!r}")
    r_y = lever_arm_m * innovation_rad
    return _diag(r_y * r_y, heading_var_rad2)


class RejectionRun:
    """Rejected updates A in a row (no applied one in between) and the heading variance they owe.

    Each rejection owes the heading the square of its disagreement beyond the gate (:meth:`rejected`:
    either sensor may have been the wrong one). Once the gyro's own health check confirms a fault (:meth:`gyro_lost`: the next
    tick finds the gyro stale, stuck or saturated) the run owes the square of its summed
    disagreement (one faulty gyro's errors share a sign), less what its rejections already added.
    A bump, a corrupted reading or the few small rejections at the start of a turn end with an
    applied update A instead.
    """

    __slots__ = ("n", "sum_rad", "covered_rad2")

    def __init__(self) -> None:
        self.n = 0
        self.sum_rad = 0.0
        self.covered_rad2 = 0.0

    def rejected(self, innovation_rad: float, explained_rad: float = 0.0) -> float:
        """Count one rejection (the heading followed the gyro by ``-innovation_rad``); the heading
        variance it owes now: the part of the disagreement the model's noise does not explain,
        ``(|y| - explained_rad)^2`` (``explained_rad``: the gate's ``sqrt(chi2 * S)``, 0 for all of it)."""
        if not (math.isfinite(explained_rad) and explained_rad >= 0.0):
            raise ValueError(f"explained_rad must be a finite number >= 0, got {explained_rad!r}")
        excess = max(0.0, abs(innovation_rad) - explained_rad)
        owed = excess * excess
        self.n += 1
        self.sum_rad += innovation_rad
        self.covered_rad2 += owed
        return owed

    def gyro_lost(self) -> float:
        """The gyro is unavailable during a run: the heading variance owed now (0 without a run)."""
        if self.n == 0:
            return 0.0
        need = self.sum_rad * self.sum_rad
        add = max(0.0, need - self.covered_rad2)
        self.covered_rad2 = max(self.covered_rad2, need)
        return add

    def applied(self) -> None:
        """An applied update A: the gyro and the encoders agree again, the run ends."""
        self.n = 0
        self.sum_rad = 0.0
        self.covered_rad2 = 0.0


def gap_inflation(gap_s: float, speed_m_s: float, yaw_rate_rad_s: float) -> PoseBlock:
    """The pose block for ``gap_s`` seconds of motion no increment will carry."""
    if not (gap_s >= 0.0 and math.isfinite(gap_s)):
        raise ValueError(f"gap_s must be a finite number >= 0, got {gap_s!r}")
    if not (math.isfinite(speed_m_s) and math.isfinite(yaw_rate_rad_s)):
        raise ValueError(f"speed and yaw rate must be finite, got {speed_m_s!r}, {yaw_rate_rad_s!r}")
    d = abs(speed_m_s) * gap_s
    a = abs(yaw_rate_rad_s) * gap_s
    return _diag(d * d, a * a)
