"""docs/wip/issue-18: the held slip model on the slippery floor's rectangle, ogc and ogca in one run per seed.

    python3 docs/wip/issue-18/held_slip_campaign.py MODE SEEDS [LAG_S]      (from the repository root, patch applied)

MODE: base (today's Gauss-Markov slip state, as simulate tells it), oracle (the held model with the world's own
episode onsets and ends, read from the emulated world: not something a robot has), held (the held model with its
detector, accel_update's candidate bank). SEEDS: comma-separated. One JSON line per seed."""
import dataclasses, sys, json, math
import numpy as np
sys.path.insert(0, ".")  # run from the repository root with the patch applied
from emulators import world as W
from firmware_bridge.estimation import accel_update as au, ikf
from firmware_bridge.config import default_config
from firmware_bridge.runtime.simulate import RunSpec, simulate_run

EVENTS = []  # (t_on, t_off) per episode of the world in this process
orig_shares = W.World._episode_shares
def shares(self, d_m):
    before = self._episode_left_m
    out = orig_shares(self, d_m)
    if self._episode_left_m > 0 and (before <= 0 or self.slip_episodes != getattr(self, "_n_ep", 0)):
        self._n_ep = self.slip_episodes
        EVENTS.append([self.t_s, None])
    if before > 0 and self._episode_left_m <= 0 and EVENTS and EVENTS[-1][1] is None:
        EVENTS[-1][1] = self.t_s
    return out
W.World._episode_shares = shares
T = [0.0, 0.0]
LASTC = []
orig_adv = ikf.IndirectKalmanFilter.advance
def adv(self, t_s, dt_s, *a, **k):
    T[0], T[1] = t_s - dt_s, t_s
    if self._c is not None:
        LASTC[:] = [self._c]
    if self._c is not None and self._c.slip_held and MODE == "oracle":
        self._c.slip_oracle = oracle
    return orig_adv(self, t_s, dt_s, *a, **k)
ikf.IndirectKalmanFilter.advance = adv
LAG = float(sys.argv[3]) if len(sys.argv) > 3 else 0.0
def oracle(inc):
    t0, t1 = T[0] - LAG, T[1] - LAG
    onset = any(t0 < e[0] <= t1 for e in EVENTS)
    if onset and len(sys.argv) > 4: print("onset step", t0, t1)
    ended = bool(EVENTS) and EVENTS[-1][1] is not None and EVENTS[-1][1] <= t1
    return onset, ended

MODE = sys.argv[1]
seeds = [int(x) for x in sys.argv[2].split(",")]
cfg = default_config()
cfg = cfg.replace(accel=dataclasses.replace(cfg.accel, enabled=True, lever_arm_m=[0.10, 0.0, 0.05]))
noise = {}
if MODE in ("oracle", "held"):
    noise = {"accel_slip_rate_per_m": 0.2, "accel_slip_loss_mean": 0.05, "accel_slip_loss_std": 0.025,
             "accel_slip_length_m": 0.25}
cfg = cfg.replace(filter=dataclasses.replace(cfg.filter, noise={**cfg.filter.noise, **noise}))
modes = ("ogc", "ogca") if MODE != "base" else ("ogc", "ogca")
for seed in seeds:
    EVENTS.clear()
    r = simulate_run(RunSpec(seed=seed, modes=modes, floor="slippery", config=cfg))
    print(json.dumps({"seed": seed, "mode": MODE, "ogc": r.metrics["ogc"]["final_error_m"], "ogca": r.metrics["ogca"]["final_error_m"],
                      "nees": {k: v for k, v in r.metrics["ogca"].items() if "nees" in k}, "counts": {k: v for k, v in LASTC[0].counts.items() if "slip" in k or "rejected" in k} if LASTC else None, "episodes": len(EVENTS)}, default=str), flush=True)
if len(sys.argv) > 4:
    print(EVENTS)
