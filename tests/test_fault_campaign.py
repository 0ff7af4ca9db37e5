"""The standard fault campaign through the whole stack on the simulated clock.

One drive (figure-eight, 5 laps, lockstep) with every fault once and one without.
Each fault must be seen by the bridge as what it is, counted, and recovered from;
no reader or tick may raise, every record carries ``valid``, every covariance is
symmetric positive definite, and the final error stays close to the fault-free run.
The table is printed (visible with ``pytest -s`` or in the captured output of a failure).
"""

from __future__ import annotations

import pytest

from emulators.faults import STANDARD_CAMPAIGN, Fault, format_table, run_campaign

pytestmark = pytest.mark.module_time(s=16)  # the longest modules start first (tests/conftest.py)


@pytest.fixture(scope="module")
def campaign():
    result = run_campaign(STANDARD_CAMPAIGN, seed=5)
    print("\n" + format_table(result))
    return result


def _row(result, name):
    (row,) = [r for r in result.rows if r["fault"] == name]
    return row


def test_invariants_hold_through_every_fault(campaign):
    assert campaign.reader_errors == 0  # no exception escaped a reader or the tick (they log at ERROR)
    assert campaign.invalid_cov == 0  # every record's pose covariance symmetric positive definite
    assert campaign.missing_valid == 0
    assert campaign.counts["full_covariance_spd"]
    assert campaign.records > 3000


def test_every_fault_is_seen_counted_and_recovered(campaign):
    assert [r["fault"] for r in campaign.rows] == [f.name for f in STANDARD_CAMPAIGN]
    for row in campaign.rows:
        assert row["count"] > 0, row
        assert row["outcome"] == "recovered", row


@pytest.mark.parametrize(("fault", "label"), [("compass_stuck", "compass stuck"), ("gyro_stuck", "gyro stuck"),
                                              ("compass_dead", "compass stale"), ("gyro_missing", "gyro stale"),
                                              ("gyro_saturated", "gyro stale"), ("encoders_frozen", "encoders stuck"),
                                              ("compass_steel", "B rejected"), ("link_lost", "robot lost")])
def test_the_bridge_names_the_fault(campaign, fault, label):
    assert label in _row(campaign, fault)["seen"]


def test_drops_are_counted_by_reason(campaign):
    c = campaign.counts
    # P2OS bit flips: frames thrown away by the decoder, counted (checksum, length or resync junk)
    hits = c["transport"]["stream"]["corrupt"]
    dec = c["robot_decoder"]
    assert hits > 0 and 0 < dec["bad_checksum"] + dec["bad_length"] <= hits and dec["junk_bytes"] > 0
    # I2C garbage: torn / out-of-range reads and timeouts counted by the compass driver, read errors by the gyro
    assert c["compass"]["timeout"] > 0 and c["compass"]["torn_read"] + c["compass"]["out_of_range"] > 0
    assert c["compass"]["no_device"] > 0  # compass_dead: NACKs
    assert c["gyro"]["read_errors"] > 0 and c["gyro"]["saturated"] > 0
    # the emulator's own view of the robot faults
    assert c["emulator"]["watchdog_stops"] == 1 and c["emulator"]["deaf_bytes"] > 0
    assert c["emulator"]["encoders_suppressed"] == 20  # 2 s of missing ENCODERpacs at 10 Hz
    assert c["robot"]["link_lost"] == 1 and c["robot"]["connects"] == 2
    assert c["bridge"]["compass_stuck"] > 0 and c["bridge"]["encoders_stuck"] > 0


def test_final_error_stays_close_to_the_fault_free_run(campaign):
    assert campaign.final_error_clean_m < 0.3
    assert campaign.final_error_m < campaign.final_error_clean_m + 0.25


def test_unknown_fault_names_are_refused():
    with pytest.raises(ValueError, match="unknown fault"):
        Fault("compass_on_fire", 1.0)
