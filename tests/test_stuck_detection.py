"""Stuck-sensor detection: the detector on hand-made sequences, then each input through the whole
stack on the simulated clock (reported as health "stuck", not fused, cleared by the first change),
and the standstill case: a still robot's gyro repeats itself legitimately and its output is bias."""

from __future__ import annotations

import dataclasses
import math

import pytest

from emulators.backend import build_rig
from emulators.rig import RigOptions
from firmware_bridge.config import default_config
from firmware_bridge.runtime.assembly import build_station
from firmware_bridge.runtime.clock import SimClock
from firmware_bridge.runtime.watchdogs import StuckDetector, StuckLimits, rotating


# -- the detector ---------------------------------------------------------------------------------
def test_identical_while_moving_is_stuck_on_the_nth_reading():
    d = StuckDetector("x", StuckLimits(identical_n=3))
    assert [d.observe(0.1 * i, 7) for i in range(4)] == [False, False, True, True]
    assert d.state(0.35) == "stuck" and d.episodes == 1 and d.stuck_readings == 2
    assert d.observe(0.4, 8) is False and d.state(0.4) == "ok"  # the first change clears it


def test_identical_at_standstill_needs_the_long_limit():
    moving = {"v": False}
    d = StuckDetector("gyro", StuckLimits(identical_n=3, still_identical_n=6), moving=lambda: moving["v"])
    assert [d.observe(i, 512) for i in range(6)] == [False] * 5 + [True]
    d.observe(6, 511)
    # two readings while still, then motion: only readings taken while moving count toward identical_n
    out = []
    for i, m in enumerate([False, True, True, True]):
        moving["v"] = m
        out.append(d.observe(10 + i, 600))
    assert out == [False, False, False, True]


def test_state_waiting_and_stale():
    d = StuckDetector("c", StuckLimits(identical_n=2, timeout_s=0.5))
    assert d.state(0.0) == "waiting"
    d.observe(1.0, 1)
    assert d.state(1.4) == "ok" and d.state(1.6) == "stale"


def test_rotating_predicate():
    rate = {"r": None}
    p = rotating(lambda: rate["r"], 0.2)
    assert p() is False
    rate["r"] = -0.25
    assert p() is True
    rate["r"] = math.nan
    assert p() is False


def test_limits_are_checked():
    with pytest.raises(ValueError):
        StuckLimits(identical_n=1)
    with pytest.raises(ValueError):
        StuckLimits(identical_n=10, still_identical_n=5)


# -- through the stack ---------------------------------------------------------------------------------
def _station(cfg=None, seed=3, errors="none", **rig_kw):
    clock = SimClock()
    rig = build_rig(clock, RigOptions(seed=seed, errors=errors, nonsystematic=False, **rig_kw))
    records = []
    st = build_station(cfg or default_config(), clock, rig=rig, on_record=records.append)
    st.start_simulated(connect_timeout_s=10)
    st.records = records
    return st


@pytest.fixture
def station():
    st = _station()
    yield st
    st.stop()
    st.close()
    st.rig.close()


def _window(records, t0, t1):
    return [r for r in records if t0 <= r["t"] < t1]


def test_gyro_stuck_while_driving(station):
    clock, rig = station.clock, station.rig
    station.robot.enable_motors(True)
    station.robot.vel(200)
    clock.advance(3.0)
    rig.gyro.stuck = True
    t0 = clock.now()
    clock.advance(0.4)
    assert station.bridge.health.state["gyro"] == "ok"  # 50 identical counts at 100 Hz: not yet
    clock.advance(1.0)
    assert station.bridge.health.state["gyro"] == "stuck"
    late = _window(station.records, t0 + 0.7, clock.now())
    assert late and all(r["updates"]["A"] == "skipped" and r["valid"] for r in late)
    rig.gyro.stuck = False
    clock.advance(0.5)
    assert station.bridge.health.state["gyro"] == "ok"
    assert any(r["updates"]["A"] == "applied" for r in _window(station.records, clock.now() - 0.3, clock.now()))


def test_compass_stuck_while_turning(station):
    clock, rig = station.clock, station.rig
    station.robot.enable_motors(True)
    station.robot.rvel(20)
    clock.advance(3.0)
    rig.compass.stuck = True
    t0 = clock.now()
    clock.advance(3.0)
    assert station.bridge.health.state["compass"] == "stuck"
    late = _window(station.records, t0 + 2.5, clock.now())
    assert late and all(r["updates"]["B"] == "skipped" for r in late)
    assert station.bridge.counts["compass_stuck"] > 0
    rig.compass.stuck = False
    clock.advance(1.0)
    assert station.bridge.health.state["compass"] == "ok"
    assert any(r["updates"]["B"] == "applied" for r in _window(station.records, clock.now() - 0.5, clock.now()))


def test_compass_repeating_at_standstill_is_not_stuck(station):
    station.rig.compass.stuck = True  # a still robot: its heading really does not change
    station.clock.advance(30.0)
    assert station.bridge.health.state["compass"] == "ok"


def test_encoders_frozen_while_turning_hold_the_pose_marked_invalid(station):
    clock, rig = station.clock, station.rig
    station.robot.enable_motors(True)
    station.robot.rvel(30)
    clock.advance(3.0)
    rig.pioneer.encoders_frozen = rig.pioneer.body.encoder_ticks()
    t0 = clock.now()
    clock.advance(2.0)
    assert station.bridge.health.state["encoders"] == "stuck"
    late = _window(station.records, t0 + 1.3, clock.now())
    assert late and all(r["valid"] is False for r in late)
    assert len({r["theta_rad"] for r in late}) == 1  # held
    rig.pioneer.encoders_frozen = None
    clock.advance(1.0)
    assert station.bridge.health.state["encoders"] == "ok"
    assert station.records[-1]["valid"]


def _idle_station(source, null_s):
    cfg = default_config()
    cfg = cfg.replace(gyro=dataclasses.replace(cfg.gyro, source=source, null_calibration_s=null_s))
    return _station(cfg, seed=11, errors="table1", can_enabled=False)


def test_gyropac_at_standstill_repeats_counts_but_is_not_stuck():
    st = _idle_station("gyropac", 2.0)
    try:
        seen = set()
        for _ in range(60):
            st.clock.advance(1.0)
            seen.add(st.bridge.health.state["gyro"])
        assert seen == {"ok"}
        print("GYROpac longest run of identical counts at standstill:", st.gyro_feed.stuck.max_run)
        assert st.gyro_feed.stuck.max_run >= 3  # it did repeat itself, legitimately
    finally:
        st.stop()
        st.close()
        st.rig.close()


def test_standstill_gyro_output_is_bias_and_the_filter_learns_it():
    st = _idle_station("i2c-adc", 0.0)  # no null calibration: the filter must learn the whole bias
    try:
        truth = st.rig.true_calibration()["bias_g_rad_s"]
        assert abs(truth) > 1e-3  # seed 11 draws a clear bias
        st.clock.advance(0.15)
        first = st.records[0]["calib"]["bias_g_rad_s"], st.records[0]["calib_sigma"]["bias_g_rad_s"]
        assert first[0] == 0.0  # no calibration file: the filter starts from zero bias
        st.clock.advance(60.0)
        est, sigma = st.records[-1]["calib"]["bias_g_rad_s"], st.records[-1]["calib_sigma"]["bias_g_rad_s"]
        assert st.bridge.health.state["gyro"] == "ok"
        assert sigma < first[1] / 3
        assert abs(est - truth) < max(3 * sigma, 2e-4)
        assert abs(est - truth) < abs(truth) / 10
    finally:
        st.stop()
        st.close()
        st.rig.close()
