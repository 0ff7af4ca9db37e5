"""Print the standard fault campaign's table (fault, count, outcome, errors) for the README.

    python3 benchmarks/fault_campaign.py [--seed 5] [--route figure-eight] [--laps 5] [--accel]

Runs the whole stack in lockstep on the simulated clock twice (with the faults of
``emulators.faults.STANDARD_CAMPAIGN`` and without) and prints one row per fault.
``--accel`` enables the accelerometer (``[accel] enabled``, lever arm (0.10, 0, 0.05) m) and
adds its faults (``ACCEL_CAMPAIGN``, after the standard ones: the route is lengthened to cover
them). Its I2C traffic shares the bus, so the I2C fault windows hit other transactions and the
standard rows differ a little from a run without it.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import time

from emulators.faults import ACCEL_CAMPAIGN, STANDARD_CAMPAIGN, format_table, run_campaign
from firmware_bridge.config import default_config

#: one figure-eight lap (two circles of 1 m radius at 0.2 m/s), seconds: to lengthen the route for --accel
FIGURE_EIGHT_LAP_S = 4 * math.pi / 0.2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--route", default="figure-eight")
    ap.add_argument("--laps", type=int, default=5)
    ap.add_argument("--accel", action="store_true", help="also the accelerometer and its faults")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    faults, cfg, laps = STANDARD_CAMPAIGN, default_config(), args.laps
    if args.accel:
        faults = STANDARD_CAMPAIGN + ACCEL_CAMPAIGN
        cfg = cfg.replace(accel=dataclasses.replace(cfg.accel, enabled=True, lever_arm_m=[0.10, 0.0, 0.05]))
        if args.route == "figure-eight":
            laps = max(laps, math.ceil((ACCEL_CAMPAIGN[-1].end_s + 15.0) / FIGURE_EIGHT_LAP_S))
    t0 = time.perf_counter()
    result = run_campaign(faults, seed=args.seed, route=args.route, laps=laps, config=cfg)
    print(format_table(result))
    print(f"wall time {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
