"""A tick that raises in a simulation fails the run with its error (live, the scheduler logs it and goes on).

Before, a config the filter could not run with (``accel_slip_length_m = 0``, now refused by the config
check as well) made every one of a run's ticks raise: each was logged, and ``simulate`` printed a summary
of a run that had fused nothing and exited 0.
"""

from __future__ import annotations

import pytest

from firmware_bridge.cli import main
from firmware_bridge.runtime.bridge import NavigationBridge
from firmware_bridge.runtime.simulate import RunSpec, simulate_run


def _failing_at(monkeypatch, step_no: int) -> dict[str, int]:
    steps = {"n": 0}
    real = NavigationBridge.step

    def step(self, inputs):
        steps["n"] += 1
        if steps["n"] >= step_no:  # from this step on: a retry of the run fails too
            raise ZeroDivisionError("float division by zero")
        return real(self, inputs)

    monkeypatch.setattr(NavigationBridge, "step", step)
    return steps


def test_the_run_stops_at_the_failing_tick_and_raises_its_error(monkeypatch):
    steps = _failing_at(monkeypatch, 40)
    with pytest.raises(RuntimeError, match="tick failed: ZeroDivisionError: float division by zero"):
        simulate_run(RunSpec(modes=("og",)))
    assert steps["n"] == 40  # no tick after it


def test_simulate_names_the_seed_and_its_error_and_exits_1(monkeypatch, capsys):
    _failing_at(monkeypatch, 40)
    code = main(["-q", "simulate", "--runs", "1", "--workers", "1", "--modes", "og", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert err == ["firmware-bridge: simulate: seed 1: failed 2 times: RuntimeError: tick failed: "
                   "ZeroDivisionError: float division by zero", "firmware-bridge: simulate: no run succeeded"]
