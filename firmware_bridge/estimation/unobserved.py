"""Covariance for what the filter knows it did not observe: a rejected update A, an encoder gap.

The error model (model.py) propagates the noise of the sensors it fuses. Two
events leave an error that no fused sensor carries, and the filter knows when
they happen; each adds a 3x3 pose block (x, y, theta: m^2, m rad, rad^2) to P
through :meth:`IndirectKalmanFilter.inflate_pose`, so the covariance covers the
error instead of the NEES reporting it later::

    rejected update A (|z1| beyond the gate: the encoders and the gyro disagree by y)
        the heading followed one of them over the interval (the gyro), and either
        may have been the wrong one (a bump: the encoders; a gyro fault that the
        health checks did not catch yet: the gyro):
            var(theta) += y^2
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

__all__ = ["rejected_a_inflation", "gap_inflation"]

PoseBlock = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


def _diag(pos_var_m2: float, heading_var_rad2: float) -> PoseBlock:
    return ((pos_var_m2, 0.0, 0.0), (0.0, pos_var_m2, 0.0), (0.0, 0.0, heading_var_rad2))


def rejected_a_inflation(innovation_rad: float, lever_arm_m: float) -> PoseBlock:
    """The pose block after update A was rejected with innovation ``y`` (rad)."""
    if not (math.isfinite(innovation_rad) and math.isfinite(lever_arm_m) and lever_arm_m >= 0.0):
        raise ValueError(f"need a finite innovation and a lever arm >= 0, got {innovation_rad!r}, {lever_arm_m!r}")
    y2 = innovation_rad * innovation_rad
    return _diag(lever_arm_m * lever_arm_m * y2, y2)


def gap_inflation(gap_s: float, speed_m_s: float, yaw_rate_rad_s: float) -> PoseBlock:
    """The pose block for ``gap_s`` seconds of motion no increment will carry."""
    if not (gap_s >= 0.0 and math.isfinite(gap_s)):
        raise ValueError(f"gap_s must be a finite number >= 0, got {gap_s!r}")
    if not (math.isfinite(speed_m_s) and math.isfinite(yaw_rate_rad_s)):
        raise ValueError(f"speed and yaw rate must be finite, got {speed_m_s!r}, {yaw_rate_rad_s!r}")
    d = abs(speed_m_s) * gap_s
    a = abs(yaw_rate_rad_s) * gap_s
    return _diag(d * d, a * a)
