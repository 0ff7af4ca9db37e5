import sys; sys.path.insert(0, "docs/wip/issue-18")
from held_slip_straight import run, HELD
from firmware_bridge.estimation.noise import NoiseConfig
import numpy as np
for loss in (0.025, 0.05, 0.075):
    eh, eg, on = [], [], []
    for seed in range(1, 13):
        e, f = run(NoiseConfig(**HELD), loss, 15.0, seed=seed)
        eh.append(e); on.append(f._c.counts["slip_onsets"])
        e0, _ = run(NoiseConfig(accel_slip_std=0.0122, accel_slip_length_m=0.125), loss, 15.0, seed=seed)
        eg.append(e0)
    print(f"loss {loss}: loss {loss*250:.1f} mm; held |err| mean {np.mean(np.abs(eh))*1000:.1f} mm, GM {np.mean(np.abs(eg))*1000:.1f} mm, onsets per run {on}")
