"""Degraded operation on the simulated clock: the daemon's station keeps estimating through
a lost robot link and a failed compass, reports the state, and recovers when the device is back."""

from __future__ import annotations

import pytest

from emulators.backend import build_rig
from emulators.rig import RigOptions
from firmware_bridge.config import default_config
from firmware_bridge.runtime.assembly import build_station
from firmware_bridge.runtime.clock import SimClock


@pytest.fixture
def station():
    clock = SimClock()
    rig = build_rig(clock, RigOptions(seed=3, errors="none", nonsystematic=False))
    records = []
    st = build_station(default_config(), clock, rig=rig, on_record=records.append)
    st.start_simulated(null_calibration_s=1.0, connect_timeout_s=10)
    st.robot.enable_motors(True)
    st.robot.vel(200)
    st.records = records
    yield st
    st.stop()
    st.close()
    rig.close()


def _window(records, t0, t1):
    return [r for r in records if t0 <= r["t"] < t1]


def test_robot_link_lost_then_back(station):
    clock, rig = station.clock, station.rig
    clock.advance(3.0)
    t_cut = clock.now()
    x_before = station.records[-1]["x_m"]
    rig.disconnect_robot()  # the cable is pulled
    clock.advance(0.5)
    assert station.robot.state in ("lost", "syncing", "disconnected")
    # ticks keep coming, marked invalid and with the link state
    during = _window(station.records, t_cut + 0.15, t_cut + 0.5)
    assert len(during) >= 3
    assert all(r["valid"] is False and r["link"] != "connected" for r in during)
    assert station.bridge.health.state["robot"] != "ok"
    # the driver reopens the emulated port with backoff and reconnects by itself
    clock.advance(10.0)
    assert station.robot.state == "connected"
    assert station.robot.stats["link_lost"] >= 1 and station.robot.stats["reconnects"] >= 1
    station.robot.enable_motors(True)
    station.robot.vel(200)
    clock.advance(3.0)
    after = station.records[-5:]
    assert all(r["valid"] and r["link"] == "connected" for r in after)
    assert station.bridge.health.state["robot"] == "ok"
    assert after[-1]["x_m"] > x_before + 0.2  # estimating motion again, no jump from the counter restart
    truth_x = rig.truth_pose()[0]
    assert abs(after[-1]["x_m"] - truth_x) < 0.8  # motion during the outage is lost, nothing absurd


def test_compass_dead_then_back(station):
    clock, rig = station.clock, station.rig
    clock.advance(2.0)
    applied_before = sum(r["updates"]["B"] == "applied" for r in station.records)
    assert applied_before > 5
    rig.compass.dead = True  # NACKs from now on
    t_dead = clock.now()
    clock.advance(3.0)
    assert station.bridge.health.state["compass"] == "stale"
    late = _window(station.records, t_dead + 1.0, clock.now())
    assert late and all(r["updates"]["B"] == "skipped" for r in late)
    assert all(r["valid"] for r in late)  # still estimating with gyro + odometry
    assert station.compass.stats["no_device"] > 0
    rig.compass.dead = False
    clock.advance(5.0)
    assert station.bridge.health.state["compass"] == "ok"
    back = _window(station.records, clock.now() - 1.0, clock.now())
    assert any(r["updates"]["B"] == "applied" for r in back)


def test_gyro_missing_runs_without_update_a(station):
    clock, rig = station.clock, station.rig
    clock.advance(2.0)
    rig.gyro.missing = True  # the gyro's output reads 0 V: out of range, saturated samples
    t0 = clock.now()
    clock.advance(2.0)
    assert station.gyro_feed.saturated > 0
    assert station.bridge.health.state["gyro"] == "stale"
    late = _window(station.records, t0 + 0.5, clock.now())
    assert late and all(r["valid"] for r in late)  # odometry (+ compass) carry on
    assert all(r["updates"]["A"] == "skipped" for r in late)
    rig.gyro.missing = False
    clock.advance(2.0)
    assert station.bridge.health.state["gyro"] == "ok"
    assert any(r["updates"]["A"] == "applied" for r in _window(station.records, clock.now() - 0.5, clock.now()))
