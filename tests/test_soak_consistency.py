"""The soak judges consistency: a short simulated soak with faults whose NEES must be inside chi-square bands.

Band (derived, not measured): the mean of n samples of a chi-square(d) statistic. The
samples of one run are correlated (nothing observes the position, so its error is a
random walk spanning many samples), so the band of n independent draws is too narrow;
the mean of correlated draws spreads at most like one draw: the two-sided 95 % band of
chi-square(3) is [0.216, 9.35] for the pose and that of chi-square(1) [0.00098, 5.02] for
the heading (recomputed here from the quantiles, independently of the soak's summary).
Before the saturated gyro was caught at the rails, this soak's pose NEES was in the
thousands.
"""

from __future__ import annotations

import pytest

from emulators.faults import consistency_summary, run_soak
from firmware_bridge.estimation.consistency import chi2_quantile

pytestmark = pytest.mark.module_time(s=30)  # the longest modules start first (tests/conftest.py)

DURATION_S = 900.0


@pytest.fixture(scope="module")
def soak():
    # seed 1 with a fault every ~70 s: gyro saturations, a bump, lost links, compass faults, encoder gaps
    return run_soak(DURATION_S, seed=1, sample_every_s=30.0, fault_gap_s=60.0)


def test_the_faults_that_broke_consistency_were_injected(soak):
    kinds = soak["counts"]["sensor_faults"]
    assert kinds.get("gyro_saturated", 0) >= 2 and kinds.get("encoders_missing", 0) >= 1
    assert kinds.get("bump", 0) >= 1


def test_pose_and_heading_nees_inside_their_bands(soak):
    c = soak["consistency"]
    assert c["n"] == int(DURATION_S / 30.0)  # every sample after the start has an estimate
    lo3, hi3 = chi2_quantile(0.025, 3), chi2_quantile(0.975, 3)
    lo1, hi1 = chi2_quantile(0.025, 1), chi2_quantile(0.975, 1)
    assert (lo3, hi3) == pytest.approx((0.2158, 9.348), abs=1e-3)  # the chi-square(3) table
    assert lo3 <= c["pose"]["mean"] <= hi3, c["pose"]
    assert lo1 <= c["heading"]["mean"] <= hi1, c["heading"]
    assert c["pose"]["consistent"] and c["heading"]["consistent"]


def test_estimate_stays_accurate_through_the_faults(soak):
    errors = [s["error_m"] for s in soak["samples"] if "error_m" in s]
    heading = [s["heading_error_deg"] for s in soak["samples"] if "heading_error_deg" in s]
    assert max(errors) < 0.3  # fault-free soaks stay below 0.1 m; a 35 deg heading jump cost 1.5 m
    assert max(heading) < 5.0


def test_summary_verdicts_follow_the_bands():
    # an inconsistent run (NEES 50 at every sample) and a consistent one (NEES 3, heading 1)
    bad = consistency_summary([{"t_s": 30.0 * k, "nees": 50.0, "nees_heading": 20.0} for k in range(1, 41)])
    good = consistency_summary([{"t_s": 30.0 * k, "nees": 3.0, "nees_heading": 1.0} for k in range(1, 41)])
    start = consistency_summary([{"t_s": 0.1, "nees": 0.0, "nees_heading": 0.0}])
    assert not bad["pose"]["consistent"] and not bad["heading"]["consistent"]
    assert good["pose"]["consistent"] and good["pose"]["inside_independent"] and good["heading"]["consistent"]
    assert good["n"] == 40 and start["n"] == 0 and not start["pose"]["consistent"]
