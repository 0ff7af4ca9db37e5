"""A short simulated soak (10 simulated minutes, lockstep, random drives, faults sprinkled, captured).

The 24-hour run is ``benchmarks/soak_simulated.py``; this CI version checks the same things:
bounded queues, flat memory, no reader error, every covariance SPD, a consistent and accurate
estimate, and a capture that reads back.
"""

from __future__ import annotations

import math

import pytest

from emulators.faults import run_soak
from firmware_bridge.capture.reader import read_capture

pytestmark = pytest.mark.module_time(s=16)  # the longest modules start first (tests/conftest.py)

DURATION_S = 600.0


@pytest.fixture(scope="module")
def soak(tmp_path_factory):
    path = tmp_path_factory.mktemp("soak") / "soak.pcapng"
    result = run_soak(DURATION_S, seed=2, sample_every_s=60.0, fault_gap_s=60.0, capture_path=str(path))
    result["path"] = path
    return result


def test_faults_were_really_injected(soak):
    c = soak["counts"]
    assert soak["faults"] >= 5 and sum(c["sensor_faults"].values()) == soak["faults"]
    assert sum(c["transport"]["stream"].values()) > 0 and sum(c["transport"]["i2c"].values()) > 0


def test_no_errors_and_every_covariance_spd(soak):
    assert soak["reader_errors"] == 0
    assert soak["records"] >= 0.99 * DURATION_S * 10  # one record per 10 Hz tick
    assert soak["non_spd"] == 0 and soak["full_covariance_spd"]


BOUNDS = {"encoder_feed": 16, "clock_heap": 64, "commands_seen": 1000,
          "gyro_integrator": 200, "truth_rows": 72_000}


def test_queues_stay_bounded(soak):
    for s in soak["samples"]:
        for name, bound in BOUNDS.items():
            assert s["queues"][name] <= bound, (s["t_s"], name, s["queues"])
    # nothing grows with time except the truth ring buffer filling up (capacity 72 000 rows)
    half = [s for s in soak["samples"] if s["t_s"] >= DURATION_S / 2]
    for name in ("encoder_feed", "clock_heap", "gyro_integrator"):
        assert max(s["queues"][name] for s in half) <= max(s["queues"][name] for s in soak["samples"][:4]) + 8


def test_memory_is_flat(soak):
    rss = [s["rss_bytes"] for s in soak["samples"] if s["t_s"] >= 120.0]
    # the second half may grow only by what the truth record's pages take (48 B per 50 ms row) plus slack
    truth_bytes = 48 * (DURATION_S / 2) / 0.05
    assert rss[-1] - rss[len(rss) // 2] < truth_bytes + 4e6


def test_estimate_stays_accurate(soak):
    errors = [s["error_m"] for s in soak["samples"] if "error_m" in s]
    heading = [s["heading_error_deg"] for s in soak["samples"] if "heading_error_deg" in s]
    nees = [s["nees"] for s in soak["samples"] if "nees" in s]
    assert max(errors) < 0.5
    assert max(heading) < 5.0  # the compass keeps the heading bounded through every fault
    assert all(math.isfinite(v) for v in nees)
    # Consistency under faults is asserted on a longer soak in tests/test_soak_consistency.py.


def test_capture_reads_back(soak):
    reader = read_capture(soak["path"])
    names = {}
    for rec in reader:
        names[rec.interface] = names.get(rec.interface, 0) + 1
    assert reader.decode_errors == 0
    assert names.get("pioneer", 0) > 1000 and names.get("i2c-1", 0) > 10_000
