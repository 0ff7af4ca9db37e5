"""og_error_split.py's pickle summarised: the end and halfway NEES as measured and with the heading error's
second order taken out (``e + nl2``, og_error_split.py), per 100 seeds, and the runs that weigh most.

    python3 docs/wip/issue-17/og_split_summary.py RESULTS.pkl [--mode og]
"""
import argparse
import math
import pickle

import numpy as np

ap = argparse.ArgumentParser()
ap.add_argument("pickle")
ap.add_argument("--mode", default="og")
args = ap.parse_args()
res = pickle.load(open(args.pickle, "rb"))["res"]


def nees(v, p):
    return float(v @ np.linalg.solve(p, v))


rows = []
for r in res:
    m = r["modes"][args.mode]
    e, p, nl = np.array(m["e"]), np.array(m["P"]), np.array(m["nl2"])
    out = e.copy()
    out[:, :2] += nl
    rows.append((r["seed"], nees(e[9], p[9]), nees(e[-1], p[-1]), nees(out[9], p[9]), nees(out[-1], p[-1]),
                 abs(r["net_rad"]), 100 * math.hypot(*nl[-1]), math.degrees(e[-1][2])))
a = np.array(rows)
groups = [(lo, lo + 99) for lo in range(int(a[:, 0].min()), int(a[:, 0].max()) + 1, 100)]
if len(groups) > 1:
    groups.append((a[:, 0].min(), a[:, 0].max()))
for lo, hi in groups:
    g = a[(a[:, 0] >= lo) & (a[:, 0] <= hi)]
    if len(g):
        top = np.sort(g[:, 2])[-5:].sum() / g[:, 2].sum()
        print(f"seeds {g[:, 0].min():.0f}-{g[:, 0].max():.0f} ({len(g)} runs): halfway {g[:, 1].mean():.2f} -> {g[:, 3].mean():.2f}, "
              f"end {g[:, 2].mean():.2f} -> {g[:, 4].mean():.2f} (median {np.median(g[:, 2]):.2f}); five largest "
              f"{100 * top:.0f} % of the end's sum")
print(f"end NEES against |net heading change|: correlation {np.corrcoef(a[:, 2], a[:, 5])[0, 1]:.2f}; "
      f"halves by it: {a[a[:, 5] <= np.median(a[:, 5]), 2].mean():.2f} / {a[a[:, 5] > np.median(a[:, 5]), 2].mean():.2f}")
for row in sorted(rows, key=lambda q: -q[2])[:5]:
    print(f"  seed {row[0]:.0f}: end {row[2]:.2f} -> {row[4]:.2f}, net heading change {row[5]:.1f} rad, "
          f"second order {row[6]:.2f} cm, heading error {row[7]:.2f} deg")
