"""Ideal differential-drive kinematics: the physical robot the emulators share.

The body integrates the *true* pose from the true wheel surface speeds, exactly
(constant wheel speeds over a step give an arc). The motor controller of the
Pioneer emulator sets the wheel speeds; the encoder model turns the true wheel
rotation into the ticks the robot reports, through a per-wheel tick scale, so
that systematic errors live in the sensors, not in the motion.

A wheel's *rotation* (rolled distance, what its encoder counts) and its
*ground travel* (how far its contact point moved, what moves the pose) differ
by a slip term, which is zero unless the caller passes one::

    rotation of wheel i:     r_i          (m, wheel angle x radius)
    ground travel of wheel:  g_i = r_i + slip_i
    reported ticks:          round((1 + eps_i) * r_i * ticks_per_m)
    pose:                    exact arc of (g_L, g_R) over the true wheelbase

``emulators.world.World`` builds on this body and adds the error model
(wheelbase error, slip noise, bumps) and the truth record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Pose", "DiffDriveBody"]


@dataclass(frozen=True, slots=True)
class Pose:
    x_m: float
    y_m: float
    theta_rad: float  # counter-clockwise from the map x axis, unwrapped


class DiffDriveBody:
    """A differential-drive body on a time axis that only moves forward.

    ``wheelbase_m`` is the *true* distance between the wheel contact points.
    ``encoder_scale_left``/``right`` are the true ``1 + eps_i`` of each encoder.
    """

    def __init__(self, *, wheelbase_m: float = 0.357, ticks_per_m: float = 128_000.0,
                 encoder_scale_left: float = 1.0, encoder_scale_right: float = 1.0,
                 t0_s: float = 0.0) -> None:
        if wheelbase_m <= 0:
            raise ValueError(f"wheelbase_m must be > 0, got {wheelbase_m}")
        if ticks_per_m <= 0:
            raise ValueError(f"ticks_per_m must be > 0, got {ticks_per_m}")
        if encoder_scale_left <= 0 or encoder_scale_right <= 0:
            raise ValueError(f"encoder scales must be > 0, got {encoder_scale_left}, {encoder_scale_right}")
        self.wheelbase_m = wheelbase_m
        self.ticks_per_m = ticks_per_m
        self.encoder_scale_left = encoder_scale_left
        self.encoder_scale_right = encoder_scale_right
        self.t_s = t0_s
        self.x_m = 0.0
        self.y_m = 0.0
        self.theta_rad = 0.0
        self.v_left_m_s = 0.0
        self.v_right_m_s = 0.0
        self.travel_left_m = 0.0  # cumulative wheel rotation (rolled distance), what the encoders see
        self.travel_right_m = 0.0
        self.ground_left_m = 0.0  # cumulative ground travel of the contact points (rotation + slip)
        self.ground_right_m = 0.0
        self.reported_left_m = 0.0  # what the encoders measured (scale applied, before rounding)
        self.reported_right_m = 0.0

    # -- commands ---------------------------------------------------------------
    def set_wheel_speeds(self, left_m_s: float, right_m_s: float) -> None:
        """True wheel surface speeds from now on (the motor controller's output)."""
        self.v_left_m_s = float(left_m_s)
        self.v_right_m_s = float(right_m_s)

    # -- truth --------------------------------------------------------------------
    @property
    def pose(self) -> Pose:
        return Pose(self.x_m, self.y_m, self.theta_rad)

    @property
    def yaw_rate_rad_s(self) -> float:
        return (self.v_right_m_s - self.v_left_m_s) / self.wheelbase_m

    @property
    def speed_m_s(self) -> float:
        return 0.5 * (self.v_left_m_s + self.v_right_m_s)

    def encoder_ticks(self) -> tuple[int, int]:
        """Cumulative ticks each encoder reports (signed, not wrapped)."""
        return (round(self.reported_left_m * self.ticks_per_m), round(self.reported_right_m * self.ticks_per_m))

    # -- motion -------------------------------------------------------------------
    def move_wheels(self, d_left_m: float, d_right_m: float,
                    slip_left_m: float = 0.0, slip_right_m: float = 0.0) -> None:
        """Apply one step of wheel rotation ``d_*`` whose ground travel is ``d_* + slip_*``.

        The pose follows the exact arc of the ground travel; the encoders count
        the rotation through their scale.
        """
        g_left = d_left_m + slip_left_m
        g_right = d_right_m + slip_right_m
        d_center = 0.5 * (g_left + g_right)
        d_theta = (g_right - g_left) / self.wheelbase_m
        if abs(d_theta) < 1e-12:
            self.x_m += d_center * math.cos(self.theta_rad)
            self.y_m += d_center * math.sin(self.theta_rad)
        else:
            radius = d_center / d_theta
            self.x_m += radius * (math.sin(self.theta_rad + d_theta) - math.sin(self.theta_rad))
            self.y_m -= radius * (math.cos(self.theta_rad + d_theta) - math.cos(self.theta_rad))
        self.theta_rad += d_theta
        self.travel_left_m += d_left_m
        self.travel_right_m += d_right_m
        self.ground_left_m += g_left
        self.ground_right_m += g_right
        self.reported_left_m += self.encoder_scale_left * d_left_m
        self.reported_right_m += self.encoder_scale_right * d_right_m

    def step_to(self, t_s: float) -> None:
        """Integrate at the current wheel speeds up to ``t_s`` (never backwards)."""
        dt = t_s - self.t_s
        if dt <= 0:
            return
        self.move_wheels(self.v_left_m_s * dt, self.v_right_m_s * dt)
        self.t_s = t_s
