"""AccelFeed: the accelerometer's integrals over an encoder interval, every sample in exactly one interval.

The expected values are the closed-form integrals of the acceleration the samples were drawn
from (not the feed's own arithmetic): a polynomial in t, integrated by hand.
"""

from __future__ import annotations

import math

import pytest

from firmware_bridge.devices.samples import AccelSample
from firmware_bridge.errors import DecodeError
from firmware_bridge.runtime.accel_feed import AccelFeed, default_accel_delay_s
from firmware_bridge.runtime.tick_inputs import TickInputs, inputs_from_event, inputs_to_event
from firmware_bridge.runtime.watchdogs import attach_stuck_detectors


def _sample(t: float, ax: float, ay: float = 0.0, *, counts=(0, 0, 256), k: int = 0, sat: bool = False):
    return AccelSample(t, ax, ay, 9.80665, counts, k, sat)


def _feed_of(fn, t0: float, t1: float, rate_hz: float = 100.0, delay_s: float = 0.0) -> AccelFeed:
    feed = AccelFeed(delay_s=delay_s)
    n = round((t1 - t0) * rate_hz)
    feed.push_many(_sample(t0 + k / rate_hz, *fn(t0 + k / rate_hz), k=k) for k in range(n + 1))
    return feed


def test_a_linear_acceleration_integrates_exactly():
    # a(t) = 0.3 + 2 t (x), -0.1 t (y): dv = integral a dt, ds = integral (t1 - t) a dt, by hand
    feed = _feed_of(lambda t: (0.3 + 2.0 * t, -0.1 * t), 0.0, 1.0)
    t0, t1 = 0.2, 0.3
    inc = feed.integrate(t0, t1)

    def dv(c0, c1):  # integral of c0 + c1 t
        return c0 * (t1 - t0) + c1 * (t1 ** 2 - t0 ** 2) / 2

    def ds(c0, c1):  # integral of (t1 - t)(c0 + c1 t) = c0 (t1 t - t^2/2) + c1 (t1 t^2/2 - t^3/3)
        f = lambda t: c0 * (t1 * t - t * t / 2) + c1 * (t1 * t * t / 2 - t ** 3 / 3)  # noqa: E731
        return f(t1) - f(t0)

    assert inc.dv_x_m_s == pytest.approx(dv(0.3, 2.0), rel=1e-12)
    assert inc.ds_x_m == pytest.approx(ds(0.3, 2.0), rel=1e-12)
    assert inc.dv_y_m_s == pytest.approx(dv(0.0, -0.1), rel=1e-12)
    assert inc.ds_y_m == pytest.approx(ds(0.0, -0.1), rel=1e-12)
    assert inc.samples == 10 and inc.first_s == pytest.approx(0.21) and inc.last_s == pytest.approx(0.3)
    assert inc.mean_x_m_s2 == pytest.approx(0.3 + 2.0 * 0.25, rel=1e-12)


def test_interval_ends_between_samples_are_interpolated():
    feed = _feed_of(lambda t: (1.0 + t, 0.0), 0.0, 1.0)
    t0, t1 = 0.2049, 0.3123  # neither on the 10 ms grid: a(t0), a(t1) from the neighbours
    inc = feed.integrate(t0, t1)
    assert inc.dv_x_m_s == pytest.approx((t1 - t0) + (t1 ** 2 - t0 ** 2) / 2, rel=1e-12)


def test_a_smooth_motion_double_integral_matches_the_displacement():
    # x(t) = A sin(w t): the displacement beyond v(t0) (t1 - t0) against the samples of a(t) = -A w^2 sin(w t)
    A, w = 0.05, 2 * math.pi * 0.7
    feed = _feed_of(lambda t: (-A * w * w * math.sin(w * t), 0.0), 0.0, 2.0)
    t0, t1 = 0.5, 0.6
    inc = feed.integrate(t0, t1)
    v0 = A * w * math.cos(w * t0)
    truth = A * math.sin(w * t1) - A * math.sin(w * t0) - v0 * (t1 - t0)
    # linear interpolation between samples h apart errs by at most h^2 max|a''| / 8 anywhere
    bound = 0.01 ** 2 * A * w ** 4 / 8
    assert inc.ds_x_m == pytest.approx(truth, abs=bound * (t1 - t0) ** 2 / 2)
    assert inc.dv_x_m_s == pytest.approx(A * w * (math.cos(w * t1) - math.cos(w * t0)), abs=bound * (t1 - t0))


def test_tiled_intervals_count_every_sample_once_and_sum_to_the_whole():
    feed = AccelFeed(delay_s=0.0)
    ts = [0.01 * k + 0.003 for k in range(101)]
    feed.push_many(_sample(t, 0.5, 0.1, k=k) for k, t in enumerate(ts))
    edges = [0.0103, 0.112, 0.2, 0.315, 0.41, 0.55, 0.77, 0.9999]
    incs = [feed.integrate(a, b) for a, b in zip(edges, edges[1:])]
    assert sum(i.samples for i in incs) == sum(1 for t in ts if edges[0] < t <= edges[-1])
    assert sum(i.dv_x_m_s for i in incs) == pytest.approx(0.5 * (edges[-1] - edges[0]), rel=1e-12)
    assert sum(i.dv_y_m_s for i in incs) == pytest.approx(0.1 * (edges[-1] - edges[0]), rel=1e-12)
    assert len(feed) < 30  # what lies before the last interval is gone but one sample


def test_no_sample_inside_is_none_and_the_tail_is_held():
    feed = AccelFeed(delay_s=0.0)
    assert feed.integrate(0.0, 0.1) is None
    feed.push_many([_sample(0.05, 1.0), _sample(0.06, 1.0)])
    assert feed.integrate(0.06, 0.1) is None  # nothing inside (0.06, 0.1]
    assert feed.integrate(0.1, 0.1) is None
    feed2 = AccelFeed(delay_s=0.0)
    feed2.push_many([_sample(0.02, 2.0), _sample(0.03, 2.0)])
    inc = feed2.integrate(0.0, 0.1)  # no sample before t0 (held from the first), none after 0.03 (held)
    assert inc.samples == 2 and inc.last_s == 0.03 and inc.dv_x_m_s == pytest.approx(0.2)


def test_the_delay_moves_each_sample_earlier():
    feed = AccelFeed(delay_s=0.005)
    feed.push_many([_sample(0.105, 1.0), _sample(0.115, 1.0)])
    inc = feed.integrate(0.09, 0.11)
    assert inc.samples == 2 and inc.first_s == pytest.approx(0.1) and inc.last_s == pytest.approx(0.11)
    assert default_accel_delay_s(100.0) == 0.005 and default_accel_delay_s(200.0) == 0.0025


def test_saturated_samples_are_counted():
    feed = AccelFeed(delay_s=0.0)
    feed.push_many([_sample(0.01, 1.0), _sample(0.02, 39.2, sat=True), _sample(0.03, 1.0)])
    inc = feed.integrate(0.0, 0.03)
    assert (inc.samples, inc.saturated) == (3, 1) and feed.saturated == 1


def test_the_stuck_detector_sees_every_sample_and_judges_by_the_encoders():
    class Enc:
        moving = True
        stuck = None

    enc = Enc()
    feed = AccelFeed()
    attach_stuck_detectors(enc, accel=feed)
    feed.push_many(_sample(0.01 * k, 0.0, counts=(1, 2, 256)) for k in range(19))
    assert not feed.stuck.stuck
    feed.push(_sample(0.2, 0.0, counts=(1, 2, 256)))  # the 20th identical triple while moving
    assert feed.stuck.stuck
    feed.push(_sample(0.21, 0.0, counts=(1, 3, 256)))
    assert not feed.stuck.stuck
    enc.moving = False
    feed.push_many(_sample(0.3 + 0.01 * k, 0.0, counts=(1, 2, 256)) for k in range(100))
    assert not feed.stuck.stuck  # never at standstill


def test_listeners_get_every_sample():
    seen = []
    feed = AccelFeed()
    feed.add_listener(seen.append)
    batch = [_sample(0.01 * k, 0.1 * k, k=k) for k in range(5)]
    feed.push_many(batch)
    assert seen == batch and feed.received == 5 and feed.last_arrival_s == 0.04


def test_the_tick_event_round_trips_the_accelerometer_increment():
    feed = _feed_of(lambda t: (0.3 + 2.0 * t, -0.1 * t), 0.0, 1.0)
    inputs = TickInputs(index=3, now_s=0.31, link="connected", health={"accel": "ok"},
                        accel=feed.integrate(0.2, 0.3))
    ev = inputs_to_event(inputs, "00")
    assert ev["acc"][:4] == [0.2, 0.3, 10, 0] and inputs_from_event(ev) == inputs
    without = TickInputs(index=3, now_s=0.31, link="connected")
    assert "acc" not in inputs_to_event(without)  # no key at all: captures without it stay as they were
    assert inputs_from_event(inputs_to_event(without)) == without


@pytest.mark.parametrize("acc", [[0.1, 0.2, 3], [0.1, 0.2, -1, 0, 0.1, 0.2, 0, 0, 0, 0],
                                 [0.1, 0.2, 3, 0, 0.1, 0.2, float("nan"), 0, 0, 0],
                                 [0.1, 0.2, 3, True, 0.1, 0.2, 0, 0, 0, 0], "x"])
def test_a_malformed_acc_row_is_a_decode_error_naming_it(acc):
    ev = inputs_to_event(TickInputs(index=0, now_s=0.0, link="connected"))
    ev["acc"] = acc
    with pytest.raises(DecodeError, match="acc"):
        inputs_from_event(ev)
