"""Shared fixtures. An autouse fixture fails any test that leaves threads behind (as pymodbus does)."""

from __future__ import annotations

import threading

import pytest

from firmware_bridge.runtime.clock import SimClock


def pytest_configure(config):
    """Keep the order below: pytest-xdist re-sorts ``--dist loadfile``'s modules by their number of
    tests unless told not to (``--no-loadscope-reorder``, the option from 3.8; 3.9 measured), which put
    the campaigns (20-odd tests, a minute or more each) among the mid-sized modules and the Dask and
    fresh-venv modules (half their time waiting) near the end. It also overrides an explicit
    ``--loadscope-reorder`` on the command line: this suite's order is the marks'."""
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    """The longest modules first, longest first; the other tests after them, in their order.

    The suite runs on two workers, one test module at a time each (``-n 2 --dist loadfile``,
    README). A module's ``module_time(s=...)`` mark is its wall time in the suite on the 2-core
    development machine (measured at the eighth stop; the statistical campaigns run on two processes of
    their own). Started last, a long module would leave one worker running it alone while the other
    sits idle.
    """
    def seconds(item) -> float:
        mark = item.get_closest_marker("module_time")
        return mark.kwargs["s"] if mark is not None else 0.0
    items.sort(key=seconds, reverse=True)


@pytest.fixture(autouse=True)
def _no_leftover_threads():
    before = set(threading.enumerate())
    yield
    leftover = []
    for t in threading.enumerate():
        # a _DummyThread is a foreign (not Python-started) thread that called into Python, e.g. the
        # Foxglove SDK's Rust server logging: it cannot be joined and is not a thread a test left running
        if t in before or not t.is_alive() or isinstance(t, threading._DummyThread):
            continue
        t.join(timeout=2.0)
        if t.is_alive():
            leftover.append(t.name)
    assert not leftover, f"test left threads running: {leftover}"


@pytest.fixture
def sim_clock() -> SimClock:
    return SimClock()
