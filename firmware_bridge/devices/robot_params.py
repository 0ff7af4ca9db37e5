"""Pioneer-2 DX conversion factors (devices.md 2.9, ARIA ``params/p2dx.p``).

A frozen dataclass, so a robot's parameters are a value: build a variant with
``dataclasses.replace`` or :meth:`RobotParams.with_config`.

``ticks_per_mm`` is an ASSUMPTION: the P2DX wheel diameter and encoder ticks per
mm are a documented gap (devices.md 5). The default 128.0 matches the emulated
body (``DiffDriveBody(ticks_per_m=128_000)``); a CONFIGpac with a non-zero
TicksMM (ARCOS) overrides it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

__all__ = ["RobotParams", "P2DX"]


@dataclass(frozen=True)
class RobotParams:
    """Conversion factors between P2OS wire units and SI units."""

    subclass: str = "p2dx"
    angle_conv_rad: float = math.tau / 4096  # rad per THPOS unit (ARIA prints 0.001534)
    dist_conv_mm: float = 0.84  # mm per XPOS/YPOS unit
    vel_conv: float = 1.0  # mm/s per wheel-velocity unit
    range_conv_mm: float = 0.268  # mm per sonar range unit
    diff_conv: float = 0.0056  # rad/s per (R - L)/2 mm/s
    vel2_divisor_mm_s: float = 20.0  # mm/s per VEL2 byte step
    gyro_scaler: float = 1.626
    ticks_per_mm: float = 128.0  # assumption, see the module docstring
    max_vel_mm_s: float = 2200.0
    max_rot_vel_deg_s: float = 500.0

    def __post_init__(self) -> None:
        for name in ("angle_conv_rad", "dist_conv_mm", "vel_conv", "range_conv_mm", "diff_conv",
                     "vel2_divisor_mm_s", "ticks_per_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")

    @property
    def wheelbase_m(self) -> float:
        """Nominal wheel separation implied by DiffConvFactor: 2 / 0.0056 mm, about 0.357 m."""
        return 2.0 / self.diff_conv / 1000.0

    @property
    def ticks_per_m(self) -> float:
        return self.ticks_per_mm * 1000.0

    @property
    def position_wrap_m(self) -> float:
        """XPOS/YPOS roll over after 32768 units (about 27.5 m on a P2DX)."""
        return 0x8000 * self.dist_conv_mm / 1000.0

    def with_config(self, ticks_mm: int) -> RobotParams:
        """Apply a CONFIGpac's TicksMM when it is non-zero (MobileSim sends 0)."""
        return replace(self, ticks_per_mm=float(ticks_mm)) if ticks_mm > 0 else self


#: the stock Pioneer-2 DX parameters
P2DX = RobotParams()
