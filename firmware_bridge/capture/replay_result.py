"""What a replay produced (of a capture, :mod:`.replay`, or of a sensor log, :mod:`.replay_csv`)."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ReplayResult"]


@dataclass
class ReplayResult:
    """What a replay produced: records per mode, counts, warnings, and how it compares with the capture."""

    records: int = 0
    ticks: int = 0
    duration_s: float = 0.0  # span of capture time covered
    wall_s: float = 0.0
    final: dict[str, dict[str, Any]] = field(default_factory=dict)  # last record per mode
    stats: Counter[str] = field(default_factory=Counter)
    warnings: list[str] = field(default_factory=list)
    first_tick_s: float | None = None
    recomputed: bool = True  # tick inputs recomputed from the bytes (False: the recorded inputs were used)
    ticks_compared: int = 0  # ticks whose records were checked against the capture's digest
    ticks_differing: int = 0
    #: the capture's ticks digest other modes' records than the replay's: nothing compared (a warning says which)
    other_modes: bool = False
    #: real-time capture: |gyro integral recomputed from the bytes - the one the tick fused|, per tick
    dpsi_diffs_rad: list[float] = field(default_factory=list)

    @property
    def identical_to_capture(self) -> bool | None:
        """Every tick's records equal the live run's; None when the capture holds nothing to compare."""
        return None if not self.ticks_compared else self.ticks_differing == 0 and self.ticks_compared == self.ticks

    @property
    def x_realtime(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else math.inf

    def bad(self, counter: str, message: str) -> None:
        """A record not replayed: counted under ``counter``; the first five of each kind are warnings."""
        self.stats[counter] += 1
        if self.stats[counter] <= 5:
            self.warnings.append(message)

    def compare_gyro(self, recomputed_rad: float | None, recorded_rad: float | None) -> None:
        """Real-time capture: a tick's gyro integral recomputed from the bytes against the one fused."""
        if (recomputed_rad is None) != (recorded_rad is None):
            self.stats["dpsi_disagreements"] += 1
        elif recomputed_rad is not None and recorded_rad is not None:
            self.dpsi_diffs_rad.append(abs(recomputed_rad - recorded_rad))

    def finish(self, *, i2c_mismatches: int, i2c_unused_reads: int, p2os: Any) -> None:
        """The counts of the replay's transports and of the robot's P2OS decoder (non-zero only)."""
        self.stats["i2c_mismatches"] += i2c_mismatches
        self.stats["i2c_unused_reads"] += i2c_unused_reads
        if self.dpsi_diffs_rad:
            self.stats["dpsi_max_diff_nrad"] += round(max(self.dpsi_diffs_rad) * 1e9)
        self.stats.update({f"p2os_{k}": v for k, v in p2os.items() if k != "frames" and v})
