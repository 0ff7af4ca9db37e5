"""The compass gate end to end, through emulator -> I2C -> driver -> feed -> bridge -> filter.

The gate is NIS against a chi-square(1) threshold whose probability sits next to it
in the config (checked at load); it must not latch: continuous rejection for
``compass_fail_after_s`` declares the compass failed, and once its innovations are
consistent again the heading is reset to it and it is fused again.
"""

from __future__ import annotations

import dataclasses
import math
import random

import pytest

from emulators.backend import build_rig
from emulators.rig import RigOptions
from firmware_bridge.config import default_config, parse_config
from firmware_bridge.errors import ConfigError
from firmware_bridge.runtime.assembly import build_station
from firmware_bridge.runtime.clock import SimClock


def _station(fail_after_s=3.0, recover_n=5, seed=4):
    cfg = default_config()
    cfg = cfg.replace(filter=dataclasses.replace(cfg.filter, compass_fail_after_s=fail_after_s,
                                                 compass_recover_consistent_n=recover_n))
    clock = SimClock()
    rig = build_rig(clock, RigOptions(seed=seed, errors="none", nonsystematic=False))
    records = []
    st = build_station(cfg, clock, rig=rig, on_record=records.append)
    st.start_simulated(null_calibration_s=1.0, connect_timeout_s=10)
    st.robot.enable_motors(True)
    st.robot.vel(150)
    st.records = records
    return st


@pytest.fixture
def station():
    st = _station()
    yield st
    st.stop()
    st.close()
    st.rig.close()


def _heading_error_deg(st):
    truth = st.rig.truth_pose()[2]
    est = st.records[-1]["theta_rad"]
    return abs(math.degrees((est - truth + math.pi) % (2 * math.pi) - math.pi))


def test_steel_for_longer_than_the_fail_time_then_recovery(station):
    st, clock, rig = station, station.clock, station.rig
    clock.advance(4.0)
    assert st.records[-1]["compass_state"] == "ok"
    rng = random.Random(1)
    # steel next to the compass: every reading 30..150 deg off either way, varying from one reading to the next
    outliers = clock.call_every(0.05, lambda: setattr(rig.compass, "offset_deg", rng.choice((-1, 1)) * rng.uniform(30.0, 150.0)))
    t_on = clock.now()
    clock.advance(2.0)
    assert st.records[-1]["compass_state"] == "rejecting"
    clock.advance(1.6)  # 3.6 s of continuous rejection > compass_fail_after_s = 3
    assert st.records[-1]["compass_state"] == "failed"
    during = [r for r in st.records if r["t"] >= t_on + 0.3]
    assert all(r["updates"]["B"] == "rejected" for r in during)
    assert all(r["valid"] for r in during)  # gyro + odometry carry on
    assert _heading_error_deg(st) < 2.0  # the steel did not pull the heading
    clock.advance(3.0)  # still failed while the outliers go on: no reset to an inconsistent compass
    assert st.records[-1]["compass_state"] == "failed" and st.filters["ogc"].counts["B_resets"] == 0
    outliers.cancel()
    rig.compass.offset_deg = 0.0  # away from the steel
    t_off = clock.now()
    clock.advance(3.0)
    after = [r for r in st.records if r["t"] >= t_off]
    statuses = [r["updates"]["B"] for r in after if r["updates"]["B"] != "skipped"]
    # the heading held, so the first clean reading is inside the gate: failed -> ok without a reset
    assert statuses[0] == "applied" and set(statuses[:15]) == {"applied"}
    assert st.records[-1]["compass_state"] == "ok" and st.filters["ogc"].counts["B_resets"] == 0
    assert _heading_error_deg(st) < 2.0


def test_short_disturbance_rejects_without_failing(station):
    st, clock, rig = station, station.clock, station.rig
    clock.advance(3.0)
    rig.compass.offset_deg = 40.0
    clock.advance(1.5)  # shorter than compass_fail_after_s
    assert st.records[-1]["compass_state"] == "rejecting"
    rig.compass.offset_deg = 0.0
    clock.advance(1.0)
    assert st.records[-1]["compass_state"] == "ok"
    assert st.filters["ogc"].counts["B_resets"] == 0  # it simply came back inside the gate


def test_unseen_heading_kick_is_recovered_through_the_compass():
    """The filter's heading goes wrong (a kick that the odometry misses and update A rejects); the
    compass, now right, is rejected, declared failed, found consistent and used to reset the heading."""
    st = _station(fail_after_s=3.0, recover_n=5, seed=6)
    try:
        st.clock.advance(3.0)
        f = st.filters["ogc"]
        f.nav.theta_rad += math.radians(30.0)  # the estimate is knocked off by 30 deg
        st.clock.advance(6.0)
        assert f.counts["B_resets"] == 1
        assert _heading_error_deg(st) < 2.0
        assert st.records[-1]["compass_state"] == "ok"
    finally:
        st.stop()
        st.close()
        st.rig.close()


@pytest.mark.parametrize(("chi2", "prob"), [(9.0, 0.0027), (10.83, 0.001), (6.635, 0.01), (3.841, 0.05)])
def test_config_accepts_a_threshold_with_its_chi_square_probability(chi2, prob):
    # table values of the chi-square(1) upper quantiles; recomputed here: P(Z^2 > t) = erfc(sqrt(t / 2))
    assert math.erfc(math.sqrt(chi2 / 2)) == pytest.approx(prob, rel=0.01)
    cfg = parse_config({"filter": {"gate_b_chi2": chi2, "gate_b_probability": prob}})
    assert cfg.filter.gate_b_chi2 == chi2


@pytest.mark.parametrize("gate", ["a", "b"])
def test_config_refuses_a_probability_that_does_not_match_its_threshold(gate):
    with pytest.raises(ConfigError) as info:
        parse_config({"filter": {f"gate_{gate}_chi2": 6.635, f"gate_{gate}_probability": 0.0027}}, "bridge.toml")
    msg = str(info.value)
    assert f"filter.gate_{gate}_probability" in msg and "bridge.toml" in msg and "0.01" in msg
