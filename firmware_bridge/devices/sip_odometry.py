"""The odometry the filter gets: ENCODER packets when the controller sends them, else the SIPs' own pose.

Many P2OS/ARCOS variants and simulators (AMRISim, MobileSim) ignore ENCODER
(#19). :class:`OdometryTracker` turns whichever the controller gives into the
same cumulative :class:`~firmware_bridge.devices.samples.EncoderSample` stream,
with ``source`` saying which::

    none --start(encoder_mode > 0)--> waiting --ENCODER packet--> encoder
      |                                  |                          |  no ENCODER packet for
      +--start(encoder_mode = 0)--+      | no ENCODER packet        |  encoder_timeout_s
                                  v      v within encoder_timeout_s v
                                  sip <-------------------------------+
                                   |  an ENCODER packet arrives: back to encoder
                                   +-------------------------------------------> encoder

SIP increments (``docs/sip-odometry.md`` is the model note): between two SIPs,
``dx, dy`` from XPOS/YPOS (15-bit counters, wrap unwrapped) times DistConvFactor,
``dtheta`` from THPOS (12 bits: 4096 units a turn; 1024 on a Pioneer 1) times
AngleConvFactor, ``ds`` the displacement along the mean heading
``theta0 + dtheta/2``, and the equivalent wheel travels
``left = ds - dtheta*b/2``, ``right = ds + dtheta*b/2`` (``b`` the nominal
wheelbase, the filter's own, so that its ``(right - left)/b`` gives back the
controller's ``dtheta`` exactly). The wheel velocities cross-check each
increment: one the wheels cannot have made (a SETO from an application, the
controller's odometry reset) is counted in ``stats["sip_pose_jumps"]`` and not
fused; a merely inconsistent one in ``stats["sip_velocity_mismatches"]``.

No double counting at a change of source: the SIP pose is the reference of what
the encoders have accounted for (updated at every ENCODER packet), so the first
SIP increment covers exactly the motion since the last encoder sample; and the
first ENCODER packet after SIP odometry only re-bases the encoder counts.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass

from firmware_bridge.devices.robot_params import RobotParams
from firmware_bridge.devices.samples import EncoderSample

__all__ = ["OdometryTracker", "SipIncrement", "sip_increment", "ODOMETRY_SOURCES", "POSITION_BITS"]

log = logging.getLogger(__name__)

ODOMETRY_SOURCES = ("none", "waiting", "encoder", "sip")
#: XPOS/YPOS are 15-bit counters on every Pioneer (ARIA masks 0x7FFF)
POSITION_BITS = 15
#: a pose increment beyond what the wheels can have made, by this factor plus the margins below, is a reset
JUMP_FACTOR = 2.0
JUMP_MARGIN_MM = 50.0
JUMP_MARGIN_RAD = 0.1


def _wrap(delta: int, span: int) -> int:
    """``delta`` modulo ``span``, into [-span/2, span/2)."""
    return (delta + span // 2) % span - span // 2


@dataclass(frozen=True, slots=True)
class SipIncrement:
    """The pose increment between two SIPs, in mm and rad."""

    dx_mm: float
    dy_mm: float
    dtheta_rad: float
    ds_mm: float  # along the mean heading
    lateral_mm: float  # across it (quantisation only, for a robot that cannot move sideways)


def sip_increment(p0: tuple[int, int, int], p1: tuple[int, int, int], params: RobotParams) -> SipIncrement:
    """From raw ``(xpos, ypos, thpos)`` ``p0`` to ``p1``, wraps unwrapped (15 bits; heading units a turn)."""
    span = 1 << POSITION_BITS
    units = params.heading_units
    dx = _wrap(p1[0] - p0[0], span) * params.dist_conv_mm
    dy = _wrap(p1[1] - p0[1], span) * params.dist_conv_mm
    dth = _wrap(p1[2] - p0[2], units) * params.angle_conv_rad
    mid = p0[2] * params.angle_conv_rad + 0.5 * dth
    c, s = math.cos(mid), math.sin(mid)
    return SipIncrement(dx, dy, dth, dx * c + dy * s, -dx * s + dy * c)


class OdometryTracker:
    """Encoder packets and SIPs in, cumulative :class:`EncoderSample` values out (see the module docstring)."""

    def __init__(self, *, encoder_timeout_s: float = 1.0, name: str = "robot") -> None:
        if not encoder_timeout_s > 0:
            raise ValueError(f"encoder_timeout_s must be > 0, got {encoder_timeout_s!r}")
        self.encoder_timeout_s = encoder_timeout_s
        self.name = name
        self.source = "none"
        self.stats: Counter[str] = Counter()
        self.encoder_packets = 0  # ever received (health: has this device produced anything?)
        self.sips = 0
        self._counter = 0
        self._total_m = (0.0, 0.0)  # cumulative left/right travel handed out
        self._offset_m = (0.0, 0.0)  # encoder samples: ticks / tpm + offset (0 until SIP odometry ran)
        self._sip_um = (0, 0)  # the ticks fields of SIP samples: micrometres of equivalent travel
        self._enc_raw: tuple[int, int] | None = None
        self._enc_ticks = (0, 0)
        self._sip_last: tuple[tuple[int, int, int], float, float, float] | None = None  # pose, t, v, w
        self._sip_ref: tuple[tuple[int, int, int], float] | None = None  # accounted for up to here
        self._vmax_mm_s = 0.0  # fastest wheel since the reference (the jump check)
        self._wmax_rad_s = 0.0
        self._prev_v_mm_s: float | None = None
        self._requested_s: float | None = None
        self._last_encoder_s: float | None = None
        self._emitted = False  # a sample handed out in this session (the feed holds a reference)

    # -- life cycle --------------------------------------------------------------------
    def open(self) -> None:
        """A new session (OPEN): the controller's counters and pose may have restarted."""
        self.source = "none"
        self._enc_raw = None
        self._sip_last = self._sip_ref = None
        self._prev_v_mm_s = None
        self._requested_s = self._last_encoder_s = None
        self._emitted = False

    def start(self, now_s: float, encoder_mode: int) -> None:
        """ENCODER ``encoder_mode`` was just requested (or 0: none will be): wait for them, or use the SIPs."""
        if encoder_mode > 0:
            self._requested_s = now_s
            if self.source in ("none", "sip"):
                self.source = "waiting" if self.source == "none" else "sip"
        else:
            self._requested_s = None
            if self.source != "sip":
                self._switch("sip", "no ENCODER packets requested")

    def _switch(self, source: str, why: str) -> None:
        if source != self.source:
            level = logging.WARNING if source == "sip" else logging.INFO
            log.log(level, "%s: odometry from %s (%s)", self.name,
                    "the SIPs' XPOS/YPOS/THPOS" if source == "sip" else "ENCODER packets", why)
            self.stats[f"to_{source}"] += 1
            self.source = source

    # -- packets -----------------------------------------------------------------------
    def on_sip(self, now_s: float, xpos: int, ypos: int, thpos: int, left_vel: int, right_vel: int,
               rot_vel: int | None, params: RobotParams) -> list[EncoderSample]:
        self.sips += 1
        pose = (xpos, ypos, thpos % params.heading_units)
        v_mm_s = max(abs(left_vel), abs(right_vel)) * params.vel_conv
        w_rad_s = (abs(math.radians(rot_vel / 10.0)) if rot_vel is not None
                   else abs(right_vel - left_vel) * params.vel_conv / 2.0 * params.diff_conv)
        mean_v = 0.5 * (left_vel + right_vel) * params.vel_conv
        prev_v, self._prev_v_mm_s = self._prev_v_mm_s, mean_v
        self._sip_last = (pose, now_s, v_mm_s, w_rad_s)
        if self._sip_ref is None:
            self._set_ref(pose, now_s, v_mm_s, w_rad_s)
            return []
        self._vmax_mm_s = max(self._vmax_mm_s, v_mm_s)
        self._wmax_rad_s = max(self._wmax_rad_s, w_rad_s)
        if self.source in ("waiting", "encoder"):
            since = self._last_encoder_s if self._last_encoder_s is not None else self._requested_s
            if since is None or now_s - since <= self.encoder_timeout_s:
                return []  # the encoders account for this motion (or will)
            self._switch("sip", f"no ENCODER packet for {now_s - since:.2f} s")
        if self.source != "sip":
            self._set_ref(pose, now_s, v_mm_s, w_rad_s)  # not started yet: nothing to account for
            return []
        ref_pose, ref_t = self._sip_ref
        dt = max(now_s - ref_t, 1e-3)
        inc = sip_increment(ref_pose, pose, params)
        allowed_mm = JUMP_FACTOR * self._vmax_mm_s * dt + JUMP_MARGIN_MM + 4.0 * params.dist_conv_mm
        allowed_rad = JUMP_FACTOR * self._wmax_rad_s * dt + JUMP_MARGIN_RAD
        if math.hypot(inc.dx_mm, inc.dy_mm) > allowed_mm or abs(inc.dtheta_rad) > allowed_rad:
            self.stats["sip_pose_jumps"] += 1
            log.warning("%s: SIP pose jumped by (%.0f mm, %.1f deg) in %.2f s, more than the wheels can have "
                        "moved (an odometry reset?): not fused", self.name, math.hypot(inc.dx_mm, inc.dy_mm),
                        math.degrees(inc.dtheta_rad), dt)
            self._set_ref(pose, now_s, v_mm_s, w_rad_s)
            return []
        if prev_v is not None and dt < 0.5:
            expected = 0.5 * (prev_v + mean_v) * dt
            if abs(inc.ds_mm - expected) > 0.25 * abs(expected) + 3.0 * params.dist_conv_mm:
                self.stats["sip_velocity_mismatches"] += 1
        out: list[EncoderSample] = []
        if not self._emitted:  # the feed's first sample only sets its reference: give it the start
            out.append(self._sample(ref_t, "sip"))
        half_b_mm = 0.5 * params.wheelbase_m * 1000.0
        d_left_mm = inc.ds_mm - inc.dtheta_rad * half_b_mm
        d_right_mm = inc.ds_mm + inc.dtheta_rad * half_b_mm
        self._total_m = (self._total_m[0] + d_left_mm / 1000.0, self._total_m[1] + d_right_mm / 1000.0)
        self._sip_um = (self._sip_um[0] + round(d_left_mm * 1000.0), self._sip_um[1] + round(d_right_mm * 1000.0))
        self.stats["sip_increments"] += 1
        out.append(self._sample(now_s, "sip"))
        self._set_ref(pose, now_s, v_mm_s, w_rad_s)
        return out

    def on_encoder(self, now_s: float, left: int, right: int, params: RobotParams) -> list[EncoderSample]:
        self.encoder_packets += 1
        self._last_encoder_s = now_s
        raw_l, raw_r = left & 0xFFFFFFFF, right & 0xFFFFFFFF
        prev = self._enc_raw
        if prev is None:  # first of the session: read as signed
            ticks = (raw_l - (1 << 32) if raw_l >= 1 << 31 else raw_l, raw_r - (1 << 32) if raw_r >= 1 << 31 else raw_r)
        else:  # one packet per SIP cycle: two wraps, no generator
            t_l, t_r = self._enc_ticks
            ticks = (t_l + _wrap(raw_l - prev[0], 1 << 32), t_r + _wrap(raw_r - prev[1], 1 << 32))
        self._enc_raw, self._enc_ticks = (raw_l, raw_r), ticks
        if self._sip_last is not None:
            self._set_ref(*self._sip_last)  # the motion up to the last SIP is the encoders' now
        tpm = params.ticks_per_m
        if self.source == "sip":
            # back to encoders: re-base the counts on what was handed out; this packet only sets the
            # reference (the SIP before it accounted for the motion up to now, in the same cycle)
            self._offset_m = (self._total_m[0] - self._enc_ticks[0] / tpm, self._total_m[1] - self._enc_ticks[1] / tpm)
            self._switch("encoder", "ENCODER packets arrive again")
            return []
        if self.source in ("none", "waiting"):
            self._switch("encoder", "ENCODER packets arrive")
        self._total_m = (self._enc_ticks[0] / tpm + self._offset_m[0], self._enc_ticks[1] / tpm + self._offset_m[1])
        return [self._sample(now_s, "encoder")]

    # -- helpers -----------------------------------------------------------------------
    def _set_ref(self, pose: tuple[int, int, int], t_s: float, v_mm_s: float, w_rad_s: float) -> None:
        self._sip_ref = (pose, t_s)
        self._vmax_mm_s = v_mm_s
        self._wmax_rad_s = w_rad_s

    def _sample(self, t_s: float, source: str) -> EncoderSample:
        self._counter += 1
        self._emitted = True
        ticks = self._enc_ticks if source == "encoder" else self._sip_um
        return EncoderSample(t_s, ticks[0], ticks[1], self._total_m[0], self._total_m[1], self._counter, source)
