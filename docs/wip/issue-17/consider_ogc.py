"""Measurement (issue 17, not in the code): ogc's compass deviation as consider states.

Run on the code of ``update-a-delay.patch`` (``git apply docs/wip/issue-17/update-a-delay.patch`` on the
commit that file names), from the repository root:

    python3 docs/wip/issue-17/consider_ogc.py consider umbmark-ccw [runs]     # or "plain", or r1,r2,...

With ``consider``, mode ogcd runs as a Schmidt-Kalman filter: its deviation block (deviation.py: the offset
error, B..E, the latency) is carried as consider states, every scalar update (A and B) leaving the block's
estimates at their prior and its own covariance as it was, the cross-covariance with the nine states updated
as usual. That is ogc with the deviation's prior as correlated noise across all headings (the correlations
the prior implies), instead of the dwell rule's independent headings. The rows labelled ogcd are that
variant; og and ogc are the patch's. Figures: docs/compass-deviation.md, last subsection.
"""

import sys

sys.path.insert(0, "benchmarks")

import numpy as np  # noqa: E402

from firmware_bridge.estimation import ikf  # noqa: E402
from firmware_bridge.estimation.state import N_STATES  # noqa: E402

orig = ikf.scalar_update


def schmidt(P, u, s, y):
    n = P.shape[0]
    Pc = P[N_STATES:, N_STATES:].copy()
    P2, dx = orig(P, u, s, y)
    if n > N_STATES:  # ogcd here (og and ogc have the nine states only): the block as consider states
        c = slice(N_STATES, n)
        P2 = P2.copy()
        dx = np.array(dx, dtype=float).copy()
        P2[c, c] = Pc
        dx[c] = 0.0
    return P2, dx


if sys.argv[1] == "consider":
    ikf.scalar_update = schmidt
import route_consistency as rc  # noqa: E402

for route in sys.argv[2].split(","):
    out = rc.campaign(route, int(sys.argv[3]) if len(sys.argv) > 3 else 20, 401, 2, ("og", "ogc", "ogcd"))
    for m, v in out["modes"].items():
        print(sys.argv[1], route, m, round(v["final_error_m"]["median"] * 100, 1),
              round(v["nees"]["mid_route_mean"], 2), round(v["nees"]["mean"], 2),
              "heading_rmse", round(v["heading_rmse_deg"]["median"], 2))
