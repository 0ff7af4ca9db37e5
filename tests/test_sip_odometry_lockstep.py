"""A robot that sends no ENCODER packets (AMRISim-like) and is a P3-DX: the whole stack in lockstep.

``[emulation] encoder_packets = false`` and ``robot_model = "p3dx"``: the
emulated controller ignores ENCODER and reports subtype p3dx with XPOS/YPOS in
0.485 mm units. The driver must learn the model at SYNC2, fall back to the SIP
odometry, and the filters must still run on it: the odometry mode reproduces
the SIP pose to its quantisation, og/ogc improve on it.
"""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

from firmware_bridge.config import default_config, override_section
from firmware_bridge.devices.samples import RobotStatus
from firmware_bridge.runtime.assembly import build_station
from firmware_bridge.runtime.clock import SimClock
from firmware_bridge.runtime.missions import make_mission
from firmware_bridge.runtime.simulate import RunSpec, simulate_run
from firmware_bridge.transport.registry import load_plugin

pytestmark = pytest.mark.module_time(s=10)  # the longest modules start first (tests/conftest.py)

P3DX_MM = 0.485  # DistConvFactor (pioneer-models.md)
UNIT_RAD = 2 * math.pi / 4096  # THPOS quantum


def amrisim_p3dx_config():
    cfg = default_config()
    return override_section(cfg, "emulation", {"encoder_packets": False, "robot_model": "p3dx"}, "test")


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


@pytest.fixture(scope="module")
def run():
    cfg = amrisim_p3dx_config()
    plugin = load_plugin("emu")
    clock = SimClock()
    e = cfg.emulation
    rig = plugin.build_rig(clock, plugin.RigOptions(seed=3, encoder_packets=e.encoder_packets,
                                                    robot_model=e.robot_model))
    records = []
    station = build_station(cfg, clock, modes=["odometry", "og", "ogc"], rig=rig, on_record=records.append)
    statuses = []
    station.robot.add_listener(lambda s: statuses.append(s) if isinstance(s, RobotStatus) else None)
    try:
        station.start_simulated()
        mission = make_mission("rectangle")
        mission.start(station.robot, clock.now())
        while clock.now() < 400 and not mission.update(clock.now(), station.robot.latest_status):
            clock.advance(0.1)
        clock.advance(1.0)
        station.stop()
        clock.advance(0.2)
    finally:
        station.close()
    truth = rig.world.truth.as_array()
    emulator_stats = dict(rig.pioneer.stats)
    rig.close()
    return {"station": station, "records": records, "statuses": statuses, "truth": truth,
            "emulator": emulator_stats}


def test_the_model_is_learnt_at_sync2_and_odometry_comes_from_the_sips(run):
    robot = run["station"].robot
    assert robot.params.subclass == "p3dx" and robot.model_source == "subtype"
    assert robot.params.dist_conv_mm == P3DX_MM
    assert run["emulator"]["encoder_requests_ignored"] >= 1  # the bridge asked; the controller ignored it
    assert robot.encoder_packets_received == 0 and robot.sips_received > 500
    assert robot.odometry_source == "sip"


def test_estimates_are_valid_and_follow_the_moving_robot(run):
    recs = [r for r in run["records"] if r["mode"] == "ogc"]
    fused = [r for r in recs if r["updates"]["A"] != "skipped"]
    assert len(fused) > 500 and all(r["valid"] for r in fused)
    moving = [s for s in run["statuses"] if s.moving]  # from the wheel speeds: the emulator's type is 0x32/0x33
    assert len(moving) > 400
    path_m = sum(math.hypot(b["x_m"] - a["x_m"], b["y_m"] - a["y_m"]) for a, b in zip(recs, recs[1:]))
    assert path_m == pytest.approx(9.0, rel=0.05)  # the 2.5 m x 2.0 m rectangle


def test_odometry_mode_is_the_sip_pose_to_its_quantisation(run):
    by_t = {s.t_s: s for s in run["statuses"]}
    odo = [r for r in run["records"] if r["mode"] == "odometry" and r["t"] in by_t]
    assert len(odo) > 500
    sts = [by_t[r["t"]] for r in odo]
    assert sts[0].x_m < 0.01  # the first fused increment starts where the robot stood at (0, 0, 0)
    # heading: the sum of the THPOS increments, exactly (same wheelbase on both sides of the conversion)
    assert max(abs(_wrap(r["theta_rad"] - s.theta_rad)) for r, s in zip(odo, sts)) < 1e-9
    # position: rounding XPOS/YPOS (q = 0.485 mm per axis) cancels along a straight line and leaks across
    # a turn by at most q*sqrt(2) per radian turned; the mean heading of each increment is off by at most
    # one THPOS quantum, i.e. that much of every mm driven goes sideways
    q_m = P3DX_MM / 1000.0
    turned = sum(abs(_wrap(b.theta_rad - a.theta_rad)) for a, b in zip(sts, sts[1:]))
    driven = sum(math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) for a, b in zip(sts, sts[1:]))
    bound_m = q_m * math.sqrt(2) * (2 + turned) + UNIT_RAD * driven
    err = [math.hypot(r["x_m"] - s.x_m, r["y_m"] - s.y_m) for r, s in zip(odo, sts)]
    print(f"odometry vs SIP pose: max {max(err) * 1000:.2f} mm, bound {bound_m * 1000:.2f} mm")
    assert max(err) <= bound_m, (max(err), bound_m)
    assert turned == pytest.approx(2 * math.pi, rel=0.05) and bound_m < 0.02


def test_og_and_ogc_improve_on_the_sip_odometry():
    cfg = amrisim_p3dx_config()
    final = {m: [] for m in ("odometry", "og", "ogc")}
    for seed in range(1, 7):
        r = simulate_run(RunSpec(seed=seed, config=cfg, modes=tuple(final)))
        assert r.counts["robot"].get("encoders", 0) == 0 and r.counts["robot"]["sips"] > 500
        for m in final:
            final[m].append(r.metrics[m]["final_error_m"])
    med = {m: statistics.median(v) for m, v in final.items()}
    print("final position error, median over seeds 1-6 (m):", med)
    assert med["og"] < 0.6 * med["odometry"] and med["ogc"] < 0.6 * med["odometry"]
    assert np.mean(final["ogc"]) < np.mean(final["odometry"])
