"""The progress reporter (plain lines on a non-terminal, a bar that is closed properly on a terminal),
and the commands that use it: simulate's runs and replay's bytes on stderr, stdout left clean."""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_bridge.capture.replay import replay_capture
from firmware_bridge.config import default_config
from firmware_bridge.runtime.progress import Progress
from firmware_bridge.runtime.simulate import RunSpec, simulate_run

pytestmark = pytest.mark.module_time(s=23)  # the longest modules start first (tests/conftest.py)

ROOT = Path(__file__).resolve().parents[1]


class FakeTime:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_plain_lines_every_interval_with_rate_and_eta_then_a_final_line():
    out, now = io.StringIO(), FakeTime()
    p = Progress("runs", unit="run", stream=out, interval_s=5.0, now=now, bar=False)
    p.start(20)
    for _ in range(20):
        now.t += 1.0  # one run a second
        p.advance(1)
    p.close()
    lines = out.getvalue().splitlines()
    # a line after 5, 10 and 15 s, then the final one (not a line for 20/20 and then the final one)
    assert lines == ["runs: 5/20 (25%), 1 run/s, ETA 15 s", "runs: 10/20 (50%), 1 run/s, ETA 10 s",
                     "runs: 15/20 (75%), 1 run/s, ETA 5 s", "runs: 20/20 (100%) in 20.0 s, 1 run/s"]


def test_bytes_are_shown_in_megabytes_and_advance_to_takes_a_position():
    out, now = io.StringIO(), FakeTime()
    p = Progress("run.pcapng", unit="B", unit_scale=True, stream=out, interval_s=0.0, now=now, bar=False)
    p.start(50_000_000)
    now.t += 2.0
    p.advance_to(10_000_000)
    p.close()
    assert out.getvalue().splitlines() == ["run.pcapng: 10.0/50.0 MB (20%), 5.0 MB/s, ETA 8 s",
                                           "run.pcapng: 10.0/50.0 MB (20%) in 2.0 s, 5.0 MB/s"]
    out = io.StringIO()
    with Progress("small.pcapng", unit="B", unit_scale=True, stream=out, now=now, bar=False).start(367_796) as p:
        now.t += 0.5
        p.advance_to(367_796)
    assert out.getvalue() == "small.pcapng: 367.8/367.8 kB (100%) in 0.5 s, 735.6 kB/s\n"


def test_disabled_or_failed_work_writes_nothing_more():
    out = io.StringIO()
    with Progress("runs", stream=out, interval_s=0.0, enabled=False, bar=False).start(3) as p:
        p.advance(3)
    assert out.getvalue() == ""
    out, now = io.StringIO(), FakeTime()
    with pytest.raises(RuntimeError), Progress("runs", stream=out, interval_s=60.0, now=now, bar=False).start(3) as p:
        p.advance(1)
        raise RuntimeError("the work failed")
    assert out.getvalue() == ""  # no final line: the error is the last word


def test_the_bar_is_closed_and_leaves_its_last_state_on_a_line_of_its_own():
    out = io.StringIO()
    p = Progress("runs", unit="run", stream=out, bar=True)
    p.start(4)
    for _ in range(4):
        p.advance(1)
    p.close()
    text = out.getvalue()
    assert text.endswith("\n")  # closed: what is printed next starts on a fresh line
    last = text.rstrip("\n").split("\r")[-1]
    assert last.startswith("runs: 100%") and "4/4" in last


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FIRMWARE_BRIDGE")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return env


def _strict_json(text: str):
    def refuse(name: str):
        raise ValueError(f"not JSON: {name}")
    return json.loads(text, parse_constant=refuse)


@pytest.mark.slow
def test_simulate_runs_20_json_shows_progress_on_stderr_and_clean_json_on_stdout(tmp_path):
    err_path = tmp_path / "err"
    light = tmp_path / "light.toml"  # cheaper runs (10 Hz gyro, no compass): the progress is what is tested
    light.write_text("[gyro]\nrate_hz = 10\n[compass]\nenabled = false\n")
    with open(err_path, "w") as err:  # `firmware-bridge simulate --runs 20 --json 2>err`
        out = subprocess.run([sys.executable, "-m", "firmware_bridge", "simulate", "--runs", "20", "--json",
                              "--modes", "odometry", "--workers", "2", "--config", str(light)],
                             stdout=subprocess.PIPE, stderr=err,
                             env=_env() | {"FIRMWARE_BRIDGE_PROGRESS_INTERVAL_S": "1"}, timeout=300, text=True)
    assert out.returncode == 0
    summary = _strict_json(out.stdout)  # stdout is the summary and nothing else
    assert summary["runs"] == 20 and summary["seeds"] == list(range(1, 21))
    lines = [ln for ln in err_path.read_text().splitlines() if ln.startswith("runs: ")]
    done = [int(re.match(r"runs: (\d+)/20 \(", ln).group(1)) for ln in lines]
    assert done == sorted(done) and done[-1] == 20
    assert re.fullmatch(r"runs: 20/20 \(100%\) in [\d.]+ s, [\d.]+ run/s", lines[-1])
    assert len(lines) >= 2 and all(re.search(r"run/s, ETA \d", ln) for ln in lines[:-1])


@pytest.fixture(scope="module")
def sim_capture(tmp_path_factory):
    path = tmp_path_factory.mktemp("cap") / "sim.pcapng"
    simulate_run(RunSpec(route="rectangle", modes=("og",), capture_path=str(path)))
    return path


def test_replay_reports_bytes_done_of_the_capture_size(sim_capture):
    calls = []
    replay_capture(sim_capture, default_config(), modes=["og"], progress=lambda done, total: calls.append((done, total)))
    size = sim_capture.stat().st_size
    assert len(calls) >= 3  # a capture of 80 s has tens of thousands of records
    assert {total for _, total in calls} == {size}
    done = [d for d, _ in calls]
    assert done == sorted(done) and 0 < done[0] < size and done[-1] == size


def test_replay_json_keeps_stdout_clean_and_prints_the_final_progress_line(sim_capture):
    out = subprocess.run([sys.executable, "-m", "firmware_bridge", "replay", str(sim_capture), "--json"],
                         capture_output=True, text=True, env=_env(), timeout=120)
    assert out.returncode == 0, out.stderr
    assert _strict_json(out.stdout)["records"] > 0
    size, (factor, prefix) = sim_capture.stat().st_size, (1e3, "k") if sim_capture.stat().st_size < 1e6 else (1e6, "M")
    shown = f"{size / factor:.1f}"
    final = [ln for ln in out.stderr.splitlines() if ln.startswith("sim.pcapng: ")]
    assert final and re.fullmatch(rf"sim\.pcapng: {shown}/{shown} {prefix}B \(100%\) in [\d.]+ s, .* {prefix}B/s",
                                  final[-1])
    quiet = subprocess.run([sys.executable, "-m", "firmware_bridge", "replay", str(sim_capture), "--json",
                            "--no-progress"], capture_output=True, text=True, env=_env(), timeout=120)
    assert quiet.returncode == 0 and not any(ln.startswith("sim.pcapng: ") for ln in quiet.stderr.splitlines())
