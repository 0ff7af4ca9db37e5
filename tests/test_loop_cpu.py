"""The loop benchmark's CPU figures: per-thread CPU adds up to the process, the split is real, wake-ups shared."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_loop.py"


@pytest.fixture(scope="module")
def result():
    spec = importlib.util.spec_from_file_location("_bench_loop_under_test", _PATH)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    try:
        yield module.bench_loop(module.LoopCase(10.0, 2.0))
    finally:
        sys.modules.pop(spec.name, None)


def test_every_tick_ran_and_the_daemon_exited_cleanly(result):
    assert result["exit_code"] == 0
    assert abs(result["ticks"] - result["expected_ticks"]) <= 2


def test_per_thread_cpu_adds_up_to_the_process_cpu(result):
    # two independent sources: the scheduler's per-thread run time and getrusage for the process
    threads = sum(result["threads_cpu_pct"].values())
    assert threads == pytest.approx(result["process_cpu_pct"], rel=0.25, abs=0.3)
    assert {"clock-events", "ikf-tick", "reader-robot"} <= result["threads_cpu_pct"].keys()


def test_the_split_gives_the_emulated_devices_a_real_share(result):
    emu, own = result["emulator_cpu_pct"], result["daemon_cpu_pct"]
    assert 0.0 < emu < result["cpu_pct"]
    assert own > 0.0
    assert emu + own == pytest.approx(result["cpu_pct"], abs=1e-6)


def test_clock_callbacks_share_the_gyro_reads_wake_ups(result):
    # 100 Hz gyro reads, 50 Hz controller, 10 Hz SIP and compass, 1 Hz world: 100 wake-ups a second, not 171
    assert 90.0 <= result["clock_wakeups_per_s"] <= 105.0
