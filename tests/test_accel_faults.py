"""The accelerometer's faults through the whole stack: seen as what they are, counted, recovered from.

One lockstep figure-eight lap with ``[accel] enabled`` and the three ADXL345 faults (stuck, dead,
garbage), and once without. While a fault lasts the accelerometer's health is not ``ok`` (stuck /
stale); after it every device is ``ok`` again; nothing raised; the driver counted the drops.
"""

from __future__ import annotations

import dataclasses

import pytest

from emulators.faults import ACCEL_CAMPAIGN, ACCEL_FAULT_SPECS, Fault, format_table, run_campaign, run_soak
from firmware_bridge.config import default_config

FAULTS = [Fault("accel_stuck", 10.0, 3.0), Fault("accel_dead", 25.0, 3.0), Fault("accel_garbage", 40.0, 3.0)]


def _config():
    cfg = default_config()
    return cfg.replace(accel=dataclasses.replace(cfg.accel, enabled=True, lever_arm_m=[0.1, 0.0, 0.05]))


@pytest.fixture(scope="module")
def campaign():
    result = run_campaign(FAULTS, seed=5, laps=1, config=_config())
    print("\n" + format_table(result))
    return result


def test_no_fault_breaks_the_invariants(campaign):
    assert campaign.reader_errors == 0 and campaign.invalid_cov == 0 and campaign.missing_valid == 0
    assert campaign.counts["full_covariance_spd"]


@pytest.mark.parametrize(("fault", "label"), [("accel_stuck", "accel stuck"), ("accel_dead", "accel stale"),
                                              ("accel_garbage", "accel stale")])
def test_each_fault_is_seen_and_recovered_from(campaign, fault, label):
    (row,) = [r for r in campaign.rows if r["fault"] == fault]
    assert row["count"] > 10 and label in row["seen"], row  # ticks with the accelerometer not ok
    assert row["outcome"] == "recovered" and row["recovery_s"] <= 2.5, row  # at most the 2 s back-off


def test_the_drops_are_counted(campaign):
    a = campaign.counts["accel"]
    assert a["no_device"] > 0  # dead: NACKs
    assert a["bad_data"] > 0  # garbage: FIFO_STATUS or data the part cannot send
    assert a["overruns"] >= 1 and a["samples_lost"] > 0  # the FIFO filled while nothing was read
    assert a["configured"] == 1 and a["ok"] > 5000


def test_the_accelerometer_does_not_move_the_estimate_yet(campaign):
    # no filter reads it (update C comes later): the faults leave the estimate as the fault-free run's
    assert campaign.final_error_m == pytest.approx(campaign.final_error_clean_m, abs=1e-12)


def test_the_accel_campaign_follows_the_standard_one():
    assert [f.name for f in ACCEL_CAMPAIGN] == [s.name for s in ACCEL_FAULT_SPECS]
    assert ACCEL_CAMPAIGN[0].start_s > 15.0 + 18.0 * 14


def test_accel_faults_need_the_accelerometer_enabled():
    with pytest.raises(ValueError, match=r"accel_dead: accelerometer faults need \[accel\] enabled"):
        run_campaign([Fault("accel_dead", 10.0, 1.0)], laps=1)
    with pytest.raises(ValueError, match="accelerometer faults need"):
        run_soak(60.0, sensor_faults=["accel_stuck"])
