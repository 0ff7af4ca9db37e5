"""Update C on the whole emulated stack: the issue's claims in short, replay, and the modes' inputs.

The campaign is the short version of ``benchmarks/update_c.py`` (50 runs per floor, in the README and
docs/update-c.md): 8 runs of the rectangle on the slippery floor (seeds 401-408) and 6 on today's (401-406), og,
ogc, ogca and oga on the same sensor stream, the accelerometer mounted at (0.10, 0, 0.05) m as the README's
example; one slippery run (seed 405) is captured for the replay test. What is asserted is what the data show.
With ogc and ogca carrying the compass deviation as consider states (docs/compass-deviation.md) the issue's 30 %
holds on the slippery floor's 50 runs (measured at the seventh stop: ogca 1.19 against ogc 1.96 cm on seeds
401-450, 39 %; 1.06 against 1.90 on 501-550, 44 %); on the 8 runs here it is 16 % (1.40 against 1.67 cm: an 8-run
median is noisy), so the bound here is 10 %, and ogca nearer than ogc run by run (8 runs: -0.36 +- 0.30 cm; 50:
-0.78 +- 0.14). On the slippery floor the filter carries the floor's slip episodes as held steps (the held slip
model, ``accel_slip_rate_per_m`` and the episodes' length and loss, the floor's own figures): ogca's NEES is inside
the band (50 runs, seeds 401-450: 3.06 halfway, 2.76 at the end against [2.36, 3.72]; on seeds 501-550 2.55 and
3.03); ogc, which cannot see a slip, stays overconfident (8.6 / 9.7).
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
import pytest

from firmware_bridge import cli
from firmware_bridge.config import default_config
from firmware_bridge.runtime.simulate import RunSpec, chi2_mean_bounds, simulation_config

pytestmark = pytest.mark.module_time(s=46)  # the longest modules start first (tests/conftest.py)

MODES = ("og", "ogc", "ogca", "oga")
N_SLIPPERY, N_TODAY = 8, 6
SEED0 = 401
#: the slippery run captured for the replay test: seed 405, where both channels of C reject (C twice, C_lat
#: four times, measured), so the replay covers a rejected interval followed along and across the track
CAPTURED = 4


def _lever_config():
    cfg = default_config()
    return cfg.replace(accel=dataclasses.replace(cfg.accel, enabled=True, lever_arm_m=[0.10, 0.0, 0.05]))


def _run(spec: RunSpec) -> tuple[Any, dict[str, list[float]], list[dict[str, Any]]]:
    """One run: its result, the NIS of ogca's two channels, and (when captured) every record."""
    import logging

    from firmware_bridge.runtime.simulate import simulate_run

    logging.getLogger().setLevel(logging.ERROR)
    nis: dict[str, list[float]] = {"C": [], "C_lat": []}
    records: list[dict[str, Any]] = []

    def keep(rec: dict[str, Any]) -> None:
        if spec.capture_path:
            records.append(rec)
        if rec["mode"] == "ogca":
            for k in nis:
                if rec["nis"].get(k) is not None:
                    nis[k].append(rec["nis"][k])

    return simulate_run(spec, on_record=keep), nis, records


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> dict[str, Any]:
    cfg = _lever_config()
    capture = tmp_path_factory.mktemp("update_c") / "ogca.pcapng"
    specs = ([RunSpec(seed=SEED0 + i, modes=MODES, floor="slippery", config=cfg,
                      capture_path=str(capture) if i == CAPTURED else None) for i in range(N_SLIPPERY)]
             + [RunSpec(seed=SEED0 + i, modes=MODES, config=cfg) for i in range(N_TODAY)])
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("fork")) as pool:
        out = list(pool.map(_run, specs))
    return {"slippery": [(r, n) for r, n, _ in out[:N_SLIPPERY]], "default": [(r, n) for r, n, _ in out[N_SLIPPERY:]],
            "capture": capture, "live": out[CAPTURED][2], "config": cfg}


def _metric(runs: list, mode: str, key: str) -> np.ndarray:
    return np.array([r.metrics[mode][key] for r, _ in runs])


@pytest.mark.slow
def test_on_the_slippery_floor_ogca_ends_nearer_than_ogc_and_is_consistent(campaign):
    runs = campaign["slippery"]
    err = {m: _metric(runs, m, "final_error_m") for m in MODES}
    assert float(np.mean(err["ogca"] - err["ogc"])) < 0.0, {m: np.median(v) for m, v in err.items()}  # run by run
    assert np.median(err["oga"]) <= 1.1 * np.median(err["og"])
    # the 30 % is the 50-run benchmark's (39 % and 44 %); 8 runs: 16 % (module docstring)
    assert np.median(err["ogca"]) <= 0.9 * np.median(err["ogc"])
    lo, hi = chi2_mean_bounds(3, N_SLIPPERY)
    for key in ("nees", "nees_mid"):  # the held slip model: ogca consistent; oga (no compass) not overconfident
        nees = {m: float(np.mean(_metric(runs, m, key))) for m in MODES}
        assert lo <= nees["ogca"] <= hi, (key, nees)
        assert nees["oga"] <= hi and nees["oga"] < 0.8 * nees["og"], (key, nees)
    assert float(np.mean(_metric(runs, "ogc", "nees"))) > hi  # ogc does not know the slips at all


@pytest.mark.slow
def test_on_todays_floor_ogca_is_no_worse_than_ogc_and_consistent(campaign):
    runs = campaign["default"]
    diff = _metric(runs, "ogca", "final_error_m") - _metric(runs, "ogc", "final_error_m")
    assert float(np.mean(diff)) < 0.003, diff  # paired, run by run (50 runs: medians 1.01 and 1.05 cm)
    lo, hi = chi2_mean_bounds(3, N_TODAY)
    for key in ("nees", "nees_mid"):
        assert lo <= float(np.mean(_metric(runs, "ogca", key))) <= hi
    # the measurement model itself: NIS of both channels chi-square(1) on average, few beyond the gate
    for name in ("C", "C_lat"):
        nis = np.concatenate([n[name] for _, n in runs])
        assert len(nis) > N_TODAY * 600
        assert 0.8 < float(np.mean(nis)) < 1.2, (name, float(np.mean(nis)))
        assert float(np.mean(nis > 9.0)) < 0.01


@pytest.mark.slow
def test_a_replay_of_an_ogca_run_is_identical_to_it(campaign, tmp_path):
    """The campaign's captured slippery run (seed 405: C and C_lat each rejected in it, followed along and
    across the track): the accelerometer increments reach the filter through the tick inputs, so a replay
    recomputes them from the recorded bytes and gets the same records."""
    from firmware_bridge.capture.replay import replay_capture

    path, live = campaign["capture"], campaign["live"]
    replayed: list[dict] = []
    result = replay_capture(path, default_config(), modes=list(MODES), on_record=replayed.append)
    assert result.identical_to_capture is True and result.ticks_compared > 500
    assert replayed == live
    mine = [r for r in live if r["mode"] == "ogca"]
    seen = {(k, r["updates"][k]) for r in mine for k in ("C", "C_lat")}
    assert {("C", "applied"), ("C", "rejected"), ("C_lat", "applied"), ("C_lat", "rejected")} <= seen
    assert set(mine[-1]["calib"]) >= {"accel_ux_m_s", "accel_bx_m_s2", "accel_uy_m_s", "accel_by_m_s2"}
    assert mine[-1]["calib"]["accel_bx_m_s2"] == pytest.approx(-9.80665 * math.sin(-0.002), abs=0.005)  # the tilt
    assert mine[-1]["calib"]["accel_by_m_s2"] == pytest.approx(9.80665 * math.sin(0.003), abs=0.005)
    # the sensor log of the same capture (capture export --csv) carries the accelerometer to ogca as well
    from firmware_bridge.capture.export import export_csv
    from firmware_bridge.capture.replay_csv import replay_sensor_log

    csv_path = tmp_path / "ogca.csv"
    export_csv(path, csv_path, default_config())
    from_log: list[dict] = []  # a sensor log has no config: the lever arm is the one given
    replay_sensor_log(csv_path, campaign["config"], modes=["ogca"], on_record=from_log.append)
    outcomes = [r["updates"]["C"] for r in from_log]
    assert outcomes.count("applied") > 0.9 * len(outcomes) > 500
    final = {k: from_log[-1][k] for k in ("x_m", "y_m")}
    assert final == pytest.approx({k: mine[-1][k] for k in ("x_m", "y_m")}, abs=0.02)


def test_the_modes_need_the_accelerometer_and_say_so(tmp_path, capsys):
    from firmware_bridge.runtime.simulate import simulate_run

    # simulate enables the emulated one for them, and only for them
    assert simulation_config(RunSpec(modes=("ogc", "oga"))).accel.enabled
    assert not simulation_config(RunSpec(modes=("ogc", "ogcd"))).accel.enabled
    assert cli.MODES[-2:] == ("oga", "ogca")
    from firmware_bridge.cli_args import SIMULATE_MODES
    from firmware_bridge.runtime.simulate import DEFAULT_MODES
    assert SIMULATE_MODES == DEFAULT_MODES and not set(SIMULATE_MODES) & {"oga", "ogca"}
    # a capture made without [accel]: replay refuses the modes with one line, exit 2
    path = tmp_path / "idle.pcapng"
    simulate_run(RunSpec(route="idle", seed=3, modes=("ogc",), capture_path=str(path)))
    assert cli.main(["-q", "replay", str(path), "--modes", "ogc,ogca", "--json", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ogca" in err[0] and "accelerometer" in err[0]
    # and run's config: mode ogca without [accel] enabled is a config error naming the key
    cfg_path = tmp_path / "bridge.toml"
    cfg_path.write_text('[filter]\nmode = "ogca"\n')
    assert cli.main(["-q", "simulate", "--config", str(cfg_path), "--modes", "ogc", "--json", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "filter.mode" in err[0] and "[accel] enabled" in err[0]
