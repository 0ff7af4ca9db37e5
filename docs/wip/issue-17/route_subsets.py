"""Route table from per-run values (route_per_run.py; python3 docs/wip/issue-17/route_subsets.py OUT.json ...): 100-run means against the 100-run band, and how many
random 20-run subsets put all 30 values (5 routes x 3 fused modes x halfway/end) inside the 20-run band."""
import json, sys
import numpy as np
from scipy.stats import chi2

def band(n, dof=3):
    return chi2.ppf(0.025, dof * n) / n, chi2.ppf(0.975, dof * n) / n

def table(path, first=None):
    d = json.load(open(path))
    routes = list(d)
    if first:
        d = {r: v[:first] for r, v in d.items()}
    n = len(d[routes[0]])
    lo, hi = band(n)
    print(f"{path}: {n} runs, band [{lo:.2f}, {hi:.2f}]")
    out = 0
    for r in routes:
        row = []
        for m in ("og", "ogc", "ogcd"):
            mid = np.mean([x[m]["nees_mid"] for x in d[r]]); end = np.mean([x[m]["nees"] for x in d[r]])
            fl = lambda v: f"**{v:.2f}**" if not lo <= v <= hi else f"{v:.2f}"
            out += (not lo <= mid <= hi) + (not lo <= end <= hi)
            med = np.median([x[m]["final_m"] for x in d[r]]) * 100
            row.append(f"{fl(mid)} / {fl(end)} ({med:.1f} cm)")
        print(f"| {r} | " + " | ".join(row) + " |")
    print("outside:", out)
    return d

def subsets(d, k=20, trials=20000, seed=1):
    routes = list(d)
    n = len(d[routes[0]])
    lo, hi = band(k)
    vals = np.array([[[x[m][q] for x in d[r]] for m in ("og", "ogc", "ogcd") for q in ("nees_mid", "nees")] for r in routes])
    vals = vals.reshape(-1, n)  # 30 x n
    rng = np.random.default_rng(seed)
    all_in = 0; outside = []
    for _ in range(trials):
        idx = rng.choice(n, k, replace=False)
        means = vals[:, idx].mean(1)
        o = int(np.sum((means < lo) | (means > hi)))
        outside.append(o); all_in += o == 0
    outside = np.array(outside)
    print(f"{k}-run subsets: all 30 inside {100 * all_in / trials:.1f} %, mean outside {outside.mean():.2f}, "
          f"one {100 * np.mean(outside == 1):.0f} %, two {100 * np.mean(outside == 2):.0f} %")

if __name__ == "__main__":
    for p in sys.argv[1:]:
        d = table(p)
        subsets(d)
