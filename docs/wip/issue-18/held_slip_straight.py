"""docs/wip/issue-18: oga with the held slip model on a straight line at 0.2 m/s, one episode of 0.25 m at 15 s;
the accelerometer white at the configured figure and seeing the velocity steps."""
import math, sys
sys.path.insert(0, ".")  # run from the repository root with the patch applied
import numpy as np
from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter
from firmware_bridge.estimation.noise import NoiseConfig
from firmware_bridge.runtime.accel_feed import AccelIncrement
DT = 0.1
HELD = dict(accel_slip_rate_per_m=0.2, accel_slip_loss_mean=0.05, accel_slip_loss_std=0.025, accel_slip_length_m=0.25)

def run(noise, loss, onset_s, seconds=30.0, seed=1, verbose=False, oracle=False, mode="oga"):
    f = IndirectKalmanFilter(FilterConfig(mode=mode, noise=noise))
    rng = np.random.default_rng(seed)
    q = noise.accel_vrw_m_s_per_rtsec
    sa = q / math.sqrt(0.01)
    t = x = 0.0
    v = 0.2
    travel_ep = None
    vprev = 0.0
    trace = []
    for k in range(round(seconds / DT)):
        t0, t = t, t + DT
        vv = 0.0 if t0 < 3.0 else v
        wheels = vv * DT
        in_ep = vv > 0 and onset_s <= t0 < onset_s + 0.25 / v - 1e-9
        ground = wheels * (1 - loss) if in_ep else wheels
        x += ground
        a = rng.normal(0, sa, 10)
        ti = t0 + 0.005 + 0.01 * np.arange(10)
        dv = float(np.sum(a) * 0.01); ds = float(np.sum((t - ti) * a) * 0.01)
        vg = ground / DT
        dvg = vg - vprev
        vprev = vg
        dv += dvg; ds += dvg * DT  # a velocity step at t0
        acc = AccelIncrement(t0, t, 10, 0, t0 + 0.005, t - 0.005, dv, 0.0, ds, 0.0)
        res = f.step(t, DT, wheels, wheels, 0.0, None, accel=acc)
        c = f._c
        if verbose and False and t<1.5 or onset_s - 0.5 <= t <= onset_s + 2.0:
            j = c.slip_col
            fs = " ".join(f"{f.extra[jj-9]:+.3f}/{math.sqrt(max(f.P[jj,jj],0)):.3f}" for jj in c.slip_cols)
            print(f"t {t:5.2f} ep {int(in_ep)} {c.slip_phase[:4]} {fs} u^ {f.extra[0]:.4f}  u^ {f.extra[0]:.4f} err {f.nav.x_m - x:+.4f} nis {res.nis.get('C') if hasattr(res,'nis') else ''}")
    return f.nav.x_m - x, f
if __name__ == "__main__":
    loss = float(sys.argv[1]) if len(sys.argv) > 1 else 0.05
    noise = NoiseConfig(**HELD)
    import firmware_bridge.estimation.accel_update as AU; AU._DEBUG = "dbg" in sys.argv
    err, f = run(noise, loss, 15.0, verbose=True)
    print("held err", err, f._c.counts)
    err0, _ = run(NoiseConfig(accel_slip_std=0.0122, accel_slip_length_m=0.125), loss, 15.0)
    print("GM err", err0, "loss", loss * 0.25)
