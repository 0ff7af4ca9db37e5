"""docs/wip/issue-18: where ogca's slippery-floor error comes from: the world with the episodes' common loss and/or the bumps'
shoves taken out; the filter the same in every variant (told the real slippery floor's figures). From the
repository root: python3 docs/wip/issue-18/world_decomposition.py {as_is,noshove,noloss,bound} SEED RUNS"""
import dataclasses, json, sys, logging
sys.path.insert(0, ".")
import numpy as np
from emulators import world as W
from firmware_bridge.config import default_config
from firmware_bridge.runtime.simulate import RunSpec, simulate_many, floor_filter_noise
logging.basicConfig(level=logging.CRITICAL)
variant, seed, runs = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
told = floor_filter_noise("slippery")
base = W.NonSystematicErrors.slippery
def patched():
    ns = base()
    if variant in ("noshove", "bound"):
        ns = dataclasses.replace(ns, bump_position_sigma_m=0.0)
    if variant in ("noloss", "bound"):
        ns = dataclasses.replace(ns, slip_episode_loss_mean=0.0, slip_episode_loss_sigma=0.0)
    return ns
W.FLOORS["slippery"] = patched
cfg = default_config()
cfg = cfg.replace(accel=dataclasses.replace(cfg.accel, enabled=True, lever_arm_m=[0.10, 0.0, 0.05]),
                  filter=dataclasses.replace(cfg.filter, noise=dict(told)))
specs = [RunSpec(seed=seed + i, modes=("og", "ogc", "ogca"), floor="slippery", config=cfg) for i in range(runs)]
res = simulate_many(specs, workers=1)
e = {m: np.array([r.metrics[m]["final_error_m"] for r in res]) for m in ("og", "ogc", "ogca")}
print(json.dumps({"variant": variant, **{m: [float(np.median(v)) * 100, float(v.mean()) * 100] for m, v in e.items()},
                  "ogca-ogc": [float((e["ogca"] - e["ogc"]).mean()) * 100,
                               float((e["ogca"] - e["ogc"]).std(ddof=1) / np.sqrt(runs)) * 100]}))
