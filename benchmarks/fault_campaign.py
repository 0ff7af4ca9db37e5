"""Print the standard fault campaign's table (fault, count, outcome, errors) for the README.

    python3 benchmarks/fault_campaign.py [--seed 5] [--route figure-eight] [--laps 5]

Runs the whole stack in lockstep on the simulated clock twice (with the faults of
``emulators.faults.STANDARD_CAMPAIGN`` and without) and prints one row per fault.
"""

from __future__ import annotations

import argparse
import logging
import time

from emulators.faults import STANDARD_CAMPAIGN, format_table, run_campaign


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--route", default="figure-eight")
    ap.add_argument("--laps", type=int, default=5)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    t0 = time.perf_counter()
    result = run_campaign(STANDARD_CAMPAIGN, seed=args.seed, route=args.route, laps=args.laps)
    print(format_table(result))
    print(f"wall time {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
