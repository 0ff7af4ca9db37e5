"""Per-run NEES (halfway, end) and final error of every fused mode on every route: for subset statistics.

    PYTHONPATH=. python3 docs/wip/issue-17/route_per_run.py SEED0 N OUT.json
"""
import json, logging, sys, time
from firmware_bridge.config import default_config
from firmware_bridge.runtime.simulate import RunSpec, simulate_many

ROUTES = ("rectangle", "umbmark-cw", "umbmark-ccw", "figure-eight", "random")
MODES = ("odometry", "gyro", "og", "ogc", "ogcd")
FUSED = ("og", "ogc", "ogcd")
seed0, n, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
logging.basicConfig(level=logging.CRITICAL)
cfg = default_config()
res = {}
for route in ROUTES:
    t0 = time.perf_counter()
    rs = simulate_many([RunSpec(route=route, seed=seed0 + i, modes=MODES, config=cfg) for i in range(n)], workers=2)
    res[route] = [{"seed": r.spec.seed, **{m: {"nees": r.metrics[m]["nees"], "nees_mid": r.metrics[m]["nees_mid"],
                                               "final_m": r.metrics[m].get("final_error_m")} for m in FUSED}}
                  for r in rs]
    print(route, f"{time.perf_counter() - t0:.0f} s", flush=True)
json.dump(res, open(out, "w"))
