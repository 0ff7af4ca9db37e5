"""``firmware-bridge calibrate compass``, the emulated module's four-point model, and the paper's robot.

The CLI runs are lockstep (every device emulated): the robot really turns in the
emulated world, the module really takes its four points through register 15.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from emulators.cmps03 import Cmps03Emulator
from emulators.world import (
    PAPER_ERRORS,
    PAPER_OUTSIDE_TABLE1,
    TABLE1_PAPER_KEYS,
    TABLE1_RANGES,
    SystematicErrors,
)
from firmware_bridge.runtime.simulate import RunResult, RunSpec, summarize
from firmware_bridge.runtime.simulate_cli import corner_label


def _cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "firmware_bridge", "-q", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_four_point_model_leaves_half_the_pointing_error_as_one_cycle_deviation():
    """By hand: a 3 deg one-cycle deviation (phase 0: 3 sin b) and a 0.5 deg two-cycle one (0.5 sin 2b);
    points exactly on N and S, E pointed 2 deg past (92) and W 2 deg short (268). The module takes them as
    90 and 270: e_E = 2 + 3 sin 92 + 0.5 sin 184 = 4.963, e_W = -2 + 3 sin 268 + 0.5 sin 536 = -4.963, so it
    removes B' = 4.963 and leaves B = -1.963 (a 2 deg one-cycle term the other way round: half the pointing
    errors' difference); e_N = e_S = 0 leaves C alone, and the two-cycle term stays."""
    truth = {"deg": 0.0}
    emu = Cmps03Emulator(bearing_deg=lambda: truth["deg"], deviation_amp_deg=3.0, deviation2_amp_deg=0.5)
    for bearing in (0.0, 92.0, 180.0, 268.0):
        truth["deg"] = bearing
        emu.write(bytes([15, 255]))
    assert emu.calibrated
    e_e = 2.0 + 3.0 * math.sin(math.radians(92.0)) + 0.5 * math.sin(math.radians(184.0))
    e_w = -2.0 + 3.0 * math.sin(math.radians(268.0)) + 0.5 * math.sin(math.radians(536.0))
    expected_b = 3.0 - 0.5 * (e_e - e_w)
    assert expected_b == pytest.approx(-1.963, abs=1e-3)
    assert emu.deviation_amp_deg == pytest.approx(abs(expected_b), abs=1e-9)
    assert emu.deviation_deg(90.0) == pytest.approx(expected_b + 0.5 * math.sin(math.radians(180.0)), abs=1e-9)
    assert emu.deviation2_amp_deg == 0.5  # the two-cycle (soft-iron) term is not the four points' to remove


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    # seed 401: a one-cycle deviation of 2.9 deg amplitude (every device emulated, lockstep)
    d = tmp_path_factory.mktemp("cal")
    example = _cli("config", "example").stdout
    (d / "bridge.toml").write_text(example.replace("\nseed = 1\n", "\nseed = 401\n"))
    return _cli("calibrate", "compass", "--config", str(d / "bridge.toml"), "--json")


def test_calibrate_compass_takes_four_points_and_removes_most_of_the_deviation(calibrated):
    assert calibrated.returncode == 0, calibrated.stderr
    report = json.loads(calibrated.stdout)
    assert [p["cardinal_deg"] for p in report["points"]] == [0.0, 90.0, 180.0, 270.0]
    assert [p["points_done"] for p in report["points"]] == [1.0, 2.0, 3.0, 4.0]
    before, after = report["before"], report["after"]
    assert before["truth_rms_deg"] > 1.5  # the emulated module's own deviation before
    assert after["truth_rms_deg"] < 0.3 * before["truth_rms_deg"]
    # measured against the gyro: it sees the deviation as it is (within its own noise) and its removal
    assert before["rms_deg"] == pytest.approx(before["truth_rms_deg"], abs=0.4)
    assert after["rms_deg"] < 0.4 * before["rms_deg"]
    assert abs(before["closure_deg"]) < 3.0  # the gyro's drift over one turn: scale error 0.78 % at most


def test_calibrate_compass_rejects_bad_usage_in_one_line():
    r = _cli("calibrate", "compass", "--headings", "3")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "--headings" in r.stderr


def test_the_32_corners_are_the_vertices_of_table_1s_box():
    rng = np.random.default_rng(0)
    seen = set()
    for k in range(32):
        s = SystematicErrors.corner(k, rng)
        values = tuple(getattr(s, key) for key in TABLE1_PAPER_KEYS)
        for key, v in zip(TABLE1_PAPER_KEYS, values):
            assert v in TABLE1_RANGES[key]
        seen.add(values)
    assert seen == set(itertools.product(*(TABLE1_RANGES[key] for key in TABLE1_PAPER_KEYS)))
    with pytest.raises(ValueError):
        SystematicErrors.corner(32, rng)
    assert corner_label("table1-corner-6") == "corner 6 (high: eps_r, b_m; the others low)"
    for key, v in PAPER_ERRORS.items():  # the paper's robot is inside Table 1, but for its gyro scale (above it)
        lo, hi = TABLE1_RANGES[key]
        assert (v > hi) if key in PAPER_OUTSIDE_TABLE1 else (lo <= v <= hi), key
    assert PAPER_OUTSIDE_TABLE1 == ("gyro_scale_error",)


def test_summary_names_the_worst_run():
    def fake(k: int, err_m: float) -> RunResult:
        metrics = {"og": {"final_error_m": err_m, "heading_rmse_deg": 1.0, "nees": 3.0, "nees_mid": 3.0}}
        return RunResult(RunSpec(seed=1, modes=("og",), errors=f"table1-corner-{k}"), 80.0, {}, metrics)

    summary = summarize([fake(0, 0.02), fake(1, 0.09), fake(2, 0.05)])
    fe = summary["modes"]["og"]["final_error_m"]
    assert fe["max"] == 0.09 and fe["worst"] == {"seed": 1, "errors": "table1-corner-1"}
    assert fe["rms"] == pytest.approx(math.sqrt((0.02 ** 2 + 0.09 ** 2 + 0.05 ** 2) / 3))


@pytest.mark.slow
def test_the_papers_robot_ends_where_the_papers_did_for_odometry(tmp_path):
    """The paper: odometry 43.6 cm off, estimate - truth (24.4, -36.1) cm; og 15.1 cm, (8.7, -12.4) cm.
    Seed 1 (README): odometry and og each within a factor 1.5 of the paper's and in its direction (og: 16.9 cm
    on seed 1, 14.8 cm the median of seeds 1-10, 10.4-16.9 cm; docs/paper-experiment.md)."""
    png = tmp_path / "paper.png"
    r = _cli("simulate", "--errors", "paper", "--plot", str(png), "--json", "--modes", "odometry,og")
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 50_000
    summary = json.loads(r.stdout)
    odo = summary["modes"]["odometry"]["final_error_m"]["median"]
    og = summary["modes"]["og"]["final_error_m"]["median"]
    assert 0.436 / 1.5 <= odo <= 0.436 * 1.5, odo
    assert 0.151 / 1.5 <= og <= 0.151 * 1.5, og
    table = summary["paper"]  # the paper's figures beside ours
    for mode, paper_xy in (("odometry", (24.4, -36.1)), ("og", (8.7, -12.4))):
        row = table[mode]
        assert row["paper_xy_cm"] == list(paper_xy)
        assert row["ours_cm"] == pytest.approx(100 * summary["modes"][mode]["final_error_m"]["median"])
        turn = math.degrees(math.atan2(row["ours_xy_cm"][1], row["ours_xy_cm"][0])
                            - math.atan2(paper_xy[1], paper_xy[0]))
        assert abs(turn) < 10.0, (mode, row)  # the paper's direction
