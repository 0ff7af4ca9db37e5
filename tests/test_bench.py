"""``firmware-bridge bench``: the JSON has the documented keys and sane values on a tiny workload.

Not a timing assertion: the figures are only checked to be positive, finite
and consistent with what was asked (row sizes, the rate run), and the
correctness checks the benchmarks make (FilterPy equality, replay identical to
the live run) are checked to have passed.
"""

from __future__ import annotations

import json
import math
import os
from argparse import Namespace

import pytest

from firmware_bridge import bench
from firmware_bridge.bench import Workload, format_table, run_benchmarks

pytestmark = pytest.mark.module_time(s=13)  # the longest modules start first (tests/conftest.py)

TINY = Workload(ikf_steps=20, batched_ns=(1, 10), batched_steps=3, replay_laps=1, simulate_repeats=1,
                simulate_all_modes=False, loop_seconds=0.5, loop_rates_hz=(50.0,), loop_cpu_rate_hz=10.0,
                loop_fifo=False)


def _positive(x) -> bool:
    return isinstance(x, float) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def tiny_result():
    return run_benchmarks(workload=TINY)


def test_every_documented_key_is_there_with_the_right_type(tiny_result):
    res = json.loads(json.dumps(tiny_result, default=str))  # survives the JSON round trip
    assert res["errors"] == {}, res["errors"]
    ikf = res["ikf_step"]
    assert _positive(ikf["project_us"])
    if ikf["filterpy_us"] is None:
        assert "filterpy" in ikf["note"].lower()
    else:
        assert _positive(ikf["filterpy_us"])
        assert ikf["max_diff"] < 1e-12
    assert res["batched"]["n"] == 10 and isinstance(res["batched"]["n"], int)
    assert _positive(res["batched"]["steps_per_s"])
    assert [r["n"] for r in res["batched_all"]] == [1, 10]
    assert _positive(res["replay_x_realtime"])
    assert _positive(res["simulate_x_realtime"])
    assert res["loop"]["rate_hz"] == 50.0
    assert isinstance(res["loop"]["lateness_p99_ms"], float) and res["loop"]["lateness_p99_ms"] >= 0.0
    m = res["mcap"]  # the MCAP sink beside the JSON-lines sink, on the same records
    assert m["items"] > m["records"] > 500
    assert _positive(m["mcap_records_per_s"]) and _positive(m["jsonl_records_per_s"])
    assert m["ratio_to_jsonl"] == pytest.approx(m["jsonl_records_per_s"] / m["mcap_records_per_s"])
    lm = res["loop_mcap"]  # the 10 Hz CPU case again with the MCAP sink, in the same run
    assert lm["rate_hz"] == 10.0 and lm["mcap_bytes"] > 0
    assert lm["cost_cpu_pct"] == pytest.approx(lm["cpu_pct"] - lm["baseline_cpu_pct"])


def test_replay_row_replays_the_capture_it_made_and_matches_the_live_run(tiny_result):
    rep = tiny_result["replay"]
    # one rectangle lap is about 75 s of capture; the replay covered it with one record per tick
    assert 60.0 < rep["live"]["sim_s"] < 100.0
    assert rep["replay"]["capture_s"] == pytest.approx(rep["live"]["sim_s"], abs=2.0)
    assert rep["replay"]["ticks"] == rep["replay"]["records"] > 500
    assert rep["replay"]["identical"] is True


def test_loop_row_ran_the_asked_rates_with_every_tick(tiny_result):
    cases = {c["rate_hz"]: c for c in tiny_result["loop_cases"] if "mcap" not in c["case"]
             and "accel" not in c["case"]}
    assert set(cases) == {50.0, 10.0}
    (with_mcap,) = [c for c in tiny_result["loop_cases"] if "mcap" in c["case"]]
    (with_accel,) = [c for c in tiny_result["loop_cases"] if "accel" in c["case"]]
    for rate, c in [*cases.items(), (10.0, with_mcap), (10.0, with_accel)]:
        assert c["exit_code"] == 0
        # ticks over the measured span: the rate times the span, give or take the edges
        assert abs(c["ticks"] - rate * c["seconds"]) <= 2
        assert c["lateness_p50_ms"] <= c["lateness_p99_ms"] <= c["lateness_max_ms"]
        # the process's CPU (getrusage) less nothing (no load thread here): a daemon running ticks uses some,
        # and no more than every core of the machine
        assert 0.0 < c["cpu_pct"] < 100.0 * (os.cpu_count() or 1)
        assert c["load_cpu_pct"] == 0.0
    assert tiny_result["loop"]["cpu_rate_hz"] == 10.0


def test_loop_accel_row_measures_the_accelerometer_reader_in_the_same_run(tiny_result):
    la = tiny_result["loop_accel"]  # the 10 Hz CPU case again with [accel] enabled
    assert la["rate_hz"] == 10.0
    assert 80.0 < la["samples_per_s"] < 120.0  # the emulated ADXL345 at 100 Hz, every sample read
    # the reader thread's own CPU (schedstat) splits into the emulated bus and the daemon's FIFO reading
    assert la["reader_thread_cpu_pct"] > la["reader_bus_cpu_pct"] > 0.0
    assert la["fifo_cpu_pct"] == pytest.approx(la["reader_thread_cpu_pct"] - la["reader_bus_cpu_pct"])
    assert la["cost_cpu_pct"] == pytest.approx(la["cpu_pct"] - la["baseline_cpu_pct"])
    assert la["baseline_cpu_pct"] == tiny_result["loop"]["cpu_pct"]


def test_table_judges_the_fifo_cost_against_one_percent():
    base = {"ikf_step": {}, "batched": {"n": 1000}, "loop": {"rate_hz": 50.0}, "errors": {}}
    for fifo, verdict in ((0.4, "meets"), (1.2, "MISSES")):
        res = {**base, "loop_accel": {"rate_hz": 10.0, "fifo_cpu_pct": fifo, "reader_thread_cpu_pct": fifo + 0.3,
                                      "reader_bus_cpu_pct": 0.3, "cpu_pct": 4.0, "baseline_cpu_pct": 3.5}}
        lines = {line.split()[0]: line for line in format_table(res).splitlines()[1:]}
        assert f"reading the FIFO {fifo:.2f} %" in lines["loop-accel"] and lines["loop-accel"].endswith(verdict)


def test_a_row_that_fails_is_reported_and_the_others_still_run(monkeypatch):
    def broken(w, out):
        raise RuntimeError("no such thing")

    monkeypatch.setattr(bench, "_ROWS", (("ikf_step", broken), ("batched", bench._row_batched)))
    res = run_benchmarks(workload=TINY)
    assert res["errors"] == {"ikf_step": "RuntimeError: no such thing"}
    assert res["ikf_step"]["project_us"] is None
    assert _positive(res["batched"]["steps_per_s"])
    table = format_table(res)
    ikf_line = next(line for line in table.splitlines() if line.startswith("ikf_step"))
    assert "not available" in ikf_line and "no such thing" in ikf_line


def test_table_judges_each_figure_against_its_target():
    res = {"ikf_step": {"project_us": 30.0, "filterpy_us": 75.0, "ratio": 0.4},
           "batched": {"n": 1000, "steps_per_s": 1.5e6}, "batched_all": [{"n": 1000, "steps_per_s": 1.5e6}],
           "replay_x_realtime": None, "simulate_x_realtime": 120.0,
           "loop": {"rate_hz": 50.0, "lateness_p99_ms": 0.4}, "errors": {"replay": "skipped"}}
    lines = {line.split()[0]: line for line in format_table(res).splitlines()[1:]}
    assert lines["ikf_step"].endswith("meets")  # 0.4 <= 0.5
    assert lines["batched"].endswith("MISSES")  # 1.5e6 < 2e6
    assert lines["simulate"].endswith("meets")  # 120 >= 100
    assert lines["loop"].endswith("meets")  # 0.4 ms < 1 ms
    assert "not available" in lines["replay"] and lines["replay"].endswith("-")


def test_cli_json_prints_one_parsable_document(monkeypatch, capsys):
    monkeypatch.setattr(bench, "run_benchmarks", lambda quick, progress=None: {
        "ikf_step": {"project_us": 1.0, "filterpy_us": None, "ratio": None}, "quick": quick})
    assert bench.bench_command(Namespace(quick=True, json=True)) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc == {"ikf_step": {"project_us": 1.0, "filterpy_us": None, "ratio": None}, "quick": True}


def test_cli_json_is_strict_json_when_a_figure_is_infinite(monkeypatch, capsys):
    monkeypatch.setattr(bench, "run_benchmarks", lambda quick, progress=None: {
        "replay_x_realtime": float("inf"), "rows": [float("nan"), 2.0]})
    assert bench.bench_command(Namespace(quick=True, json=True)) == 0
    out = capsys.readouterr().out
    assert "Infinity" not in out and "NaN" not in out
    assert json.loads(out) == {"replay_x_realtime": None, "rows": [None, 2.0]}


def test_table_shows_the_mcap_rows_beside_their_baselines():
    res = {"ikf_step": {}, "batched": {"n": 1000}, "loop": {"rate_hz": 50.0}, "errors": {},
           "mcap": {"mcap_records_per_s": 2400.0, "mcap_items_per_s": 6000.0, "jsonl_records_per_s": 12600.0,
                    "mcap_x_realtime": 43.0},
           "loop_mcap": {"rate_hz": 10.0, "cpu_pct": 5.5, "baseline_cpu_pct": 4.0, "cost_cpu_pct": 1.5,
                         "lateness_p99_ms": 0.3, "baseline_lateness_p99_ms": 0.25}}
    lines = {line.split()[0]: line for line in format_table(res).splitlines()[1:]}
    assert "2,400 records/s" in lines["mcap"] and "JSON lines 12,600 records/s" in lines["mcap"]
    assert "(+1.50 %)" in lines["loop-mcap"] and "without MCAP 4.0 %" in lines["loop-mcap"]
    assert lines["loop-mcap"].endswith("MISSES")  # 5.5 % of a core is over the 5 % target
