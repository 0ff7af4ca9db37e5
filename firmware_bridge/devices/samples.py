"""Timestamped samples, the only thing drivers hand to the rest of the bridge.

Every sample is stamped with the bridge clock's time (seconds, ``t_s``) at the
moment its bytes arrived, and carries the source's own counter where it has one
so that gaps and duplicates can be seen. Units are SI and in the field names.
Angles inside the bridge are radians, counter-clockwise; the compass bearing
keeps its wire convention (degrees, clockwise from magnetic north) next to it.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_bridge.fast_init import fast_init

__all__ = ["EncoderSample", "RobotStatus", "GyroSample", "CompassSample", "AccelSample", "LinkEvent"]


@fast_init  # built per sample on the hot paths
@dataclass(frozen=True, slots=True)
class EncoderSample:
    """Cumulative wheel travel, from ENCODER packets or from the SIPs' own pose.

    ``source`` says which (``devices/sip_odometry.py``, ``docs/sip-odometry.md``):

    * ``"encoder"``: ``left_ticks``/``right_ticks`` are the encoder counts (32-bit
      wrap unwrapped), ``left_m``/``right_m`` the counts divided by the nominal
      ticks per metre: the distance each wheel *reports*, systematic errors included;
    * ``"sip"``: the controller sends no ENCODER packets; ``left_m``/``right_m`` are
      the equivalent wheel travels of the SIP pose increments (ds along the
      heading, dtheta: left = ds - dtheta*b/2, right = ds + dtheta*b/2 with the
      model's nominal wheelbase b), and the ticks fields count micrometres of them.

    Either way the values are cumulative and continuous across a change of
    source: only their increments matter.
    """

    t_s: float
    left_ticks: int
    right_ticks: int
    left_m: float
    right_m: float
    counter: int  # odometry samples emitted so far by this driver
    source: str = "encoder"


@fast_init  # built per sample on the hot paths
@dataclass(frozen=True, slots=True)
class RobotStatus:
    """One standard motor SIP in SI units (pose is the controller's own dead reckoning)."""

    t_s: float
    moving: bool
    x_m: float  # 15-bit wrap unwrapped
    y_m: float
    theta_rad: float
    left_vel_m_s: float
    right_vel_m_s: float
    battery_v: float
    motors_on: bool
    stall_left: bool
    stall_right: bool
    bumpers_front: int
    bumpers_rear: int
    sonar_m: dict[int, float]
    counter: int


@fast_init  # built per sample on the hot paths
@dataclass(frozen=True, slots=True)
class GyroSample:
    """One rate-gyro sample.

    ``counts`` is the raw ADC reading, ``rate_rad_s`` the converted rate
    (counter-clockwise positive), ``counter`` the source's sample counter
    (CAN frame counter, ADC read number, GYROpac sample index), ``source``
    one of ``"i2c-adc"``, ``"can-adc"``, ``"gyropac"``.
    """

    t_s: float
    rate_rad_s: float
    counts: int
    counter: int
    source: str
    saturated: bool = False
    temperature_c: float | None = None


@fast_init  # built per sample on the hot paths
@dataclass(frozen=True, slots=True)
class CompassSample:
    """One CMPS03 reading: bearing clockwise from magnetic north, and robot heading."""

    t_s: float
    bearing_deg: float
    heading_rad: float  # theta_C = wrap(offset - bearing), counter-clockwise, radians
    counter: int


@fast_init  # built per sample on the hot paths
@dataclass(frozen=True, slots=True)
class AccelSample:
    """One ADXL345 sample: specific force in the BODY frame (x forward, y left, z up), m/s^2.

    At rest on a level floor it reads ``(0, 0, +9.81)``: an accelerometer measures
    acceleration minus gravity. ``counts`` are the raw sensor-frame codes (x, y, z)
    as read from DATAX0..DATAZ1, ``counter`` the sample's index since the driver
    started (lost samples included, so a gap shows), ``saturated`` that a code sat
    at the clip limit of the range (the true value may be larger). ``t_s`` is the
    time the sample was taken, reconstructed from the read time (see the driver).
    """

    t_s: float
    ax_m_s2: float
    ay_m_s2: float
    az_m_s2: float
    counts: tuple[int, int, int]
    counter: int
    saturated: bool = False


def _accel_sample_init(self: AccelSample, t_s: float, ax_m_s2: float, ay_m_s2: float, az_m_s2: float,
                       counts: tuple[int, int, int], counter: int, saturated: bool = False) -> None:
    """AccelSample's constructor through its slot descriptors, as GyroSample's (3.0 -> about 1 us;
    built once per sample: 100-200 a second). Still frozen: assignment raises."""
    _A_T(self, t_s)
    _A_X(self, ax_m_s2)
    _A_Y(self, ay_m_s2)
    _A_Z(self, az_m_s2)
    _A_COUNTS(self, counts)
    _A_COUNTER(self, counter)
    _A_SAT(self, saturated)


_A_T, _A_X, _A_Y, _A_Z, _A_COUNTS, _A_COUNTER, _A_SAT = (AccelSample.__dict__[name].__set__
                                                         for name in AccelSample.__slots__)
AccelSample.__init__ = _accel_sample_init  # type: ignore[method-assign]


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """The robot link changed state: ``syncing``, ``connected`` (after a handshake: the counters may have
    restarted), ``lost`` (``transport_closed``: the port failed, else no SIP for the link timeout),
    ``disconnected``."""

    t_s: float
    state: str
    transport_closed: bool = False
