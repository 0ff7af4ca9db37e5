"""How far the gyro integral recomputed from a live capture's bytes is from the one the live run fused.

On a live run the tap stamps a chunk a few µs before the driver does, so the
gyro increment replay recomputes from the bytes differs from the recorded one
(replay fuses the recorded one: ``firmware-bridge replay --json`` reports the
largest difference as ``dpsi_max_diff_nrad``). This script gives the whole
distribution over ticks: median, p90, p99 and max of |recomputed - recorded|.

    python3 benchmarks/gyro_integral_diff.py CAPTURE.pcapng [...]
    python3 benchmarks/gyro_integral_diff.py --live 4 --seconds 30    # records its own captures first

It wraps the replay bridge's gyro step to see both values (a measurement
tool, not an interface).
"""

from __future__ import annotations

import argparse
import math
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path


def tick_differences_rad(path: str) -> list[float]:
    """|recomputed - recorded| gyro increment of every tick of a live capture where both exist."""
    from firmware_bridge.capture.replay import replay_capture
    from firmware_bridge.config import default_config

    return replay_capture(path, default_config(), use_recorded=True).dpsi_diffs_rad


def _live_capture(folder: Path, i: int, seconds: float) -> str:
    path = folder / f"live{i}.pcapng"
    subprocess.run([sys.executable, "-m", "firmware_bridge", "-q", "run", "--duration", str(seconds),
                    "--capture", str(path)], check=True, stdout=subprocess.DEVNULL)
    return str(path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("captures", nargs="*", help="live captures (.pcapng)")
    ap.add_argument("--live", type=int, default=0, help="record this many live captures first")
    ap.add_argument("--seconds", type=float, default=30.0, help="length of each live capture")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        paths = list(args.captures) + [_live_capture(Path(tmp), i, args.seconds) for i in range(args.live)]
        if not paths:
            ap.error("give captures or --live N")
        every: list[float] = []
        for p in paths:
            d = tick_differences_rad(p)
            every += d
            print(f"{Path(p).name}: {len(d)} ticks, median {_q(d, 50):.2f} µrad, p90 {_q(d, 90):.2f}, "
                  f"max {max(d, default=math.nan) * 1e6:.2f}")
    print(f"all: {len(every)} ticks, median {_q(every, 50):.2f} µrad, p90 {_q(every, 90):.2f}, "
          f"p99 {_q(every, 99):.2f}, max {max(every, default=math.nan) * 1e6:.2f}")
    return 0


def _q(values: list[float], pct: float) -> float:
    """The ``pct`` percentile in µrad (nan when there is nothing)."""
    if not values:
        return math.nan
    if len(values) == 1:
        return values[0] * 1e6
    return statistics.quantiles(values, n=100, method="inclusive")[min(int(pct), 99) - 1] * 1e6


if __name__ == "__main__":
    raise SystemExit(main())
