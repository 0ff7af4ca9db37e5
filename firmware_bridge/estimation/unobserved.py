"""Covariance for what the filter knows it did not observe: a rejected update A, an encoder gap.

The error model (model.py) propagates the noise of the sensors it fuses. Two
events leave an error that no fused sensor carries, and the filter knows when
they happen; each adds a 3x3 pose block (x, y, theta: m^2, m rad, rad^2) to P
through :meth:`IndirectKalmanFilter.inflate_pose`, so the covariance covers the
error instead of the NEES reporting it later::

    rejected update A (|z1| beyond the gate: the encoders and the gyro disagree by y)
        the heading followed the gyro over the interval. After a bump that is right
        (the gyro saw the kick, the encoders did not). If instead the gyro's health
        check trips during the run of rejections (no applied update A in between;
        the gyro found stale, stuck or saturated), the run was the fault's: the
        gyro was stuck at a rate or pinned before the check caught it, and the
        heading error taken on over the run goes into the heading; the errors of
        one faulty gyro add up (one sign), so it is their sum, not a sum of squares
        (:class:`RejectionRun`):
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

    ``heading_var_rad2``: what a run of rejections owes the heading (:meth:`RejectionRun.rejected`;
    0 for a lone rejection, a bump).
    """
    if not (math.isfinite(innovation_rad) and math.isfinite(lever_arm_m) and lever_arm_m >= 0.0
            and math.isfinite(heading_var_rad2) and heading_var_rad2 >= 0.0):
        raise ValueError(f"need a finite innovation, a lever arm >= 0 and a heading variance >= 0, got "
                         f"{innovation_rad!r}, {lever_arm_m!r}, {heading_var_rad2!r}")
    r_y = lever_arm_m * innovation_rad
    return _diag(r_y * r_y, heading_var_rad2)


class RejectionRun:
    """Rejected updates A in a row (no applied one in between) and the heading variance they owe.

    The run is owed to the heading only once the gyro's own health check confirms a fault
    (:meth:`gyro_lost`: the next tick finds the gyro stale, stuck or saturated): a bump, or the
    few small rejections at the start of a turn, end with an applied update A instead.
    """

    __slots__ = ("n", "sum_rad", "covered_rad2")

    def __init__(self) -> None:
        self.n = 0
        self.sum_rad = 0.0
        self.covered_rad2 = 0.0

    def rejected(self, innovation_rad: float) -> None:
        """Count one rejection (the heading followed the gyro by ``-innovation_rad``)."""
        self.n += 1
        self.sum_rad += innovation_rad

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
