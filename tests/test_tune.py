"""``tune``: noise settings over recorded sensor streams, stepped together in one BatchedIKF.

* The batched step has the bridge's semantics: each setting's NIS, tick by tick, equals what
  ``NavigationBridge.step`` gives with a single IndirectKalmanFilter of that setting on the
  same recorded inputs (to 1e-12), and the config's own setting reproduces the replay's records.
* On simulated captures whose emulated gyro had a known white rate noise, the ranking's
  winner is within one grid step of the angle random walk that noise means.
* Its wall time against N separate replays of the capture, measured in one run, and the
  two agree on every setting's consistency.
* Modes with block states (ogcd), which the batched filter refuses, step one single filter per
  setting (``FilterStepper``): on the nine-state modes it gives the batched stepper's codes, NIS
  and innovations tick by tick and the same sums; ``tune --mode ogcd`` finds the compass's white
  noise the world used, and its config's own setting is the replay's own ogcd filter.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from firmware_bridge.capture.replay import CaptureReplay
from firmware_bridge.cli import main
from firmware_bridge.cluster.montecarlo import config_to_plain
from firmware_bridge.config import default_config
from firmware_bridge.estimation.batched import UPDATE_CODES
from firmware_bridge.estimation.ikf import IndirectKalmanFilter
from firmware_bridge.estimation.noise import NoiseConfig
from firmware_bridge.runtime.assembly import filter_config_from
from firmware_bridge.runtime.bridge import NavigationBridge
from firmware_bridge.runtime.clock import SimClock
from firmware_bridge.runtime.feeds import EncoderFeed
from firmware_bridge.runtime.simulate import RunSpec, simulate_run
from firmware_bridge.tuning.consistency import InnovationStats, truncated_chi2_moments
from firmware_bridge.tuning.stepper import (
    BatchedStepper,
    FilterStepper,
    batched_filters,
    single_filters,
    stepper_for,
)
from firmware_bridge.tuning.streams import decode_capture
from firmware_bridge.tuning.tune import TuneTask, rank, run_tune_task

pytestmark = pytest.mark.module_time(s=25)  # the longest modules start first (tests/conftest.py)

ROOT = Path(__file__).resolve().parents[1]
#: the emulated CRS03's white rate noise, one-sided density in (deg/s)/sqrt(Hz) (emulators/crs03.py:
#: "white noise of one-sided density N sampled at fs has variance N^2 fs / 2"), so the integrated
#: angle's variance grows by N^2 / 2 per second: an angle random walk of N / sqrt(2) deg/sqrt(s)
WORLD_DENSITY_DEG_S_RTHZ = 0.1
TRUE_ARW_RAD_PER_RTSEC = math.radians(WORLD_DENSITY_DEG_S_RTHZ / math.sqrt(2.0))
#: the emulated compass's white noise set to the filter's compass figure (3.5 deg), so that update B
#: is consistent and the gyro is the figure left to find
COMPASS_NOISE_DEG = 3.5


@pytest.fixture(scope="module")
def noisy_captures(tmp_path_factory) -> list[Path]:
    d = tmp_path_factory.mktemp("tune")
    paths = []
    for seed in (1, 2):
        path = d / f"gyro-{seed}.pcapng"
        simulate_run(RunSpec(route="rectangle", seed=seed, modes=("ogc",), capture_path=str(path),
                             compass_noise_deg=COMPASS_NOISE_DEG,
                             gyro_noise_density_deg_s_rthz=WORLD_DENSITY_DEG_S_RTHZ))
        paths.append(path)
    return paths


@pytest.fixture(scope="module")
def ogc_stream(noisy_captures):
    """The first capture decoded once (its replay's ogc records kept); its tick inputs serve every mode. Its
    filter section is the nine-state ogc's (``unlearnt_deviation = "dwell"``), which the batched filter covers:
    the default ogc carries consider states and is stepped per filter (the per-filter stepper's tests)."""
    stream = decode_capture(str(noisy_captures[0]), _dwell(default_config()), mode="ogc", keep_records=True)
    return dataclasses.replace(stream, config=_dwell(stream.config))  # the capture's sections, this filter


def _dwell(cfg):
    return cfg.replace(filter=dataclasses.replace(cfg.filter, unlearnt_deviation="dwell"))


def _settings(n: int) -> list[NoiseConfig]:
    base = NoiseConfig()
    return [dataclasses.replace(base, gyro_arw_rad_per_rtsec=base.gyro_arw_rad_per_rtsec * f,
                                compass_std_deg=base.compass_std_deg * g, encoder_var_m2_per_m=1e-6 * h)
            for f, g, h in zip(np.linspace(0.5, 3.0, n), np.linspace(0.6, 1.5, n), np.linspace(2.0, 0.5, n))]


def test_the_batched_step_is_the_bridge_step_of_single_filters(ogc_stream):
    stream = ogc_stream
    noises = _settings(5)
    filters = batched_filters(stream.config, "ogc", noises, stream.startup)
    stepper = BatchedStepper(filters)
    bridges = []
    for nz in noises:  # the bridge itself, with one filter started as the station starts it
        f = IndirectKalmanFilter(dataclasses.replace(filter_config_from(stream.config, "ogc"), noise=nz),
                                 calibration=stream.startup.calibration)
        f.set_gyro_bias_prior(*stream.startup.gyro_bias_prior)
        bridges.append(NavigationBridge(clock=SimClock(), filters={"ogc": f}, encoders=EncoderFeed()))
    compared = 0
    for inputs in stream.ticks:
        codes = stepper.step(inputs)
        for i, bridge in enumerate(bridges):
            (rec,) = bridge.step(inputs)
            if codes is None:
                assert rec["updates"] == {"A": "skipped", "B": "skipped"}  # held
                continue
            for key, nis in (("A", filters.last_nis_a[i]), ("B", filters.last_nis_b[i])):
                if rec["nis"][key] is None:
                    assert math.isnan(nis)
                else:
                    assert nis == pytest.approx(rec["nis"][key], rel=1e-9, abs=1e-12), (inputs.index, i, key)
            compared += 1
    assert compared > 5 * 700
    for i, bridge in enumerate(bridges):
        p = bridge.filters["ogc"].P
        d = np.sqrt(np.diag(p))
        assert (np.abs(filters.covariance(i) - p) / np.outer(d, d)).max() < 1e-12
    # the config's own setting is the replay's own filter: same NIS as a replay's records (the same filter section)
    base = batched_filters(stream.config, "ogc", [NoiseConfig()], stream.startup)
    base_stepper = BatchedStepper(base)
    records: list[dict] = []
    replay = CaptureReplay(stream.path, stream.config, modes=["ogc"], on_record=records.append)
    replay.station.config = replay.station.config.replace(filter=stream.config.filter)
    replay.run()
    assert len(records) == len(stream.ticks)
    for inputs, rec in zip(stream.ticks, records):
        if base_stepper.step(inputs) is not None and rec["nis"]["A"] is not None:
            assert base.last_nis_a[0] == pytest.approx(rec["nis"]["A"], rel=1e-12)


def test_tune_finds_the_gyro_noise_the_world_used(noisy_captures, tmp_path):
    lo, hi, n = 0.0004, 0.0024, 6
    step = (hi - lo) / (n - 1)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, "-m", "firmware_bridge", "-q", "tune", *map(str, noisy_captures),
                           "--vary", f"gyro_arw_rad_per_rtsec={lo}:{hi}:{n}", "--workers", "2"],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    snippet = tomllib.loads(proc.stdout)
    best = snippet["filter"]["noise"]["gyro_arw_rad_per_rtsec"]
    assert abs(best - TRUE_ARW_RAD_PER_RTSEC) <= step, (best, TRUE_ARW_RAD_PER_RTSEC, proc.stderr)
    assert "captures: 2/2 (100%)" in proc.stderr
    # the snippet is a config the bridge takes as it is
    (tmp_path / "best.toml").write_text(proc.stdout)
    check = subprocess.run([sys.executable, "-m", "firmware_bridge", "config", "check", str(tmp_path / "best.toml")],
                           capture_output=True, text=True, env=env, timeout=60)
    assert check.returncode == 0, check.stderr


def _nis_means_of(records: list[dict]) -> tuple[float, float]:
    """Mean NIS of the applied updates A and B in a replay's records (what the ranking scores)."""
    a = [r["nis"]["A"] for r in records if r["updates"]["A"] == "applied"]
    b = [r["nis"]["B"] for r in records if r["updates"]["B"] == "applied"]
    return sum(a) / len(a), sum(b) / len(b)


def test_tune_against_n_separate_replays_same_verdicts(noisy_captures):
    """N settings: one decode and one pass (the default ogc, with its consider states: one filter per
    setting), against N replays each with its setting. The speed-up is benchmarks/bench_cluster.py's."""
    path = str(noisy_captures[1])
    cfg = default_config()
    settings = [{}] + [{"gyro_arw_rad_per_rtsec": v} for v in np.linspace(4e-4, 3e-3, 11).tolist()]
    result = run_tune_task(TuneTask(path, config_to_plain(cfg), "ogc", tuple(settings)))
    ranking, current = rank([result], settings, {})
    by_value = {r["setting"]["gyro_arw_rad_per_rtsec"]: r for r in ranking}
    separate = {}
    for s in settings[1:]:
        records: list[dict] = []
        replay = CaptureReplay(path, cfg, modes=["ogc"], on_record=records.append)
        # the station builds its filters from its config when the capture's start-up is applied
        replay.station.config = replay.station.config.replace(filter=dataclasses.replace(cfg.filter, noise=s))
        replay.run()
        separate[s["gyro_arw_rad_per_rtsec"]] = _nis_means_of(records)
    for value, (mean_a, mean_b) in separate.items():
        row = by_value[value]
        assert row["nis_a"]["mean"] == pytest.approx(mean_a, rel=1e-9)
        assert row["nis_b"]["mean"] == pytest.approx(mean_b, rel=1e-9)
    m, _ = truncated_chi2_moments(result["gates"][0])
    assert current["nis_a"]["expected"] == pytest.approx(m) and 0.9 < m < 1.0


def _degraded(ticks: list) -> list:
    """The recorded ticks with what a clean simulated run lacks: encoder gaps (fused ticks dropped), the
    gyro lost after rejections (skipped A), compass readings missing (skipped B), and a compass 0.6 rad
    off for 15 s (rejected, failed, then reset to it; and again once it is right)."""
    out = []
    fused = 0
    for t in ticks:
        if t.increment is None or not t.increment.t1_s > t.increment.t0_s:
            out.append(t)
            continue
        fused += 1
        if fused % 97 == 0:
            continue  # the next increment starts after this one's end: an encoder gap
        if fused % 61 in (1, 2):
            t = dataclasses.replace(t, dpsi_rad=None)
        if t.compass is not None:
            if fused % 7 == 0:
                t = dataclasses.replace(t, compass=None)
            elif 300 <= fused < 450:
                t = dataclasses.replace(t, compass=dataclasses.replace(t.compass,
                                                                       heading_rad=t.compass.heading_rad + 0.6))
        out.append(t)
    return out


@pytest.mark.parametrize("mode", ["og", "ogc"])
def test_the_per_filter_stepper_is_the_batched_one_on_the_nine_state_modes(ogc_stream, mode):
    """Both steppers on one stream: the same codes, NIS and innovations B tick by tick (NaN in the same
    places: off, skipped), and the same InnovationStats sums to 1e-12."""
    stream = ogc_stream
    ticks = _degraded(stream.ticks)
    noises = _settings(4)
    batched = stepper_for(stream.config, mode, noises, stream.startup)
    assert isinstance(batched, BatchedStepper)  # nine states: the batched filter takes the mode
    single = FilterStepper(single_filters(stream.config, mode, noises, stream.startup))
    stats = {"batched": InnovationStats(4), "single": InnovationStats(4)}
    seen = np.zeros((2, len(UPDATE_CODES)), dtype=bool)
    for inputs in ticks:
        out = {}
        for name, stepper in (("batched", batched), ("single", single)):
            codes = stepper.step(inputs)
            out[name] = codes
            if codes is not None:
                stats[name].add(codes[0], codes[1], stepper.last_nis_a, stepper.last_nis_b, stepper.last_innovation_b)
        if out["batched"] is None:
            assert out["single"] is None
            continue
        for k in (0, 1):
            assert out["single"][k].tolist() == out["batched"][k].tolist(), inputs.index
            seen[k, out["single"][k]] = True
        for attr in ("last_nis_a", "last_nis_b", "last_innovation_b"):
            np.testing.assert_allclose(getattr(single, attr), getattr(batched, attr), rtol=1e-9, atol=1e-12,
                                       equal_nan=True, err_msg=f"{attr}, tick {inputs.index}")
    assert single.fused == batched.fused > 700 and single.held == batched.held
    assert single.encoder_gaps == batched.encoder_gaps > 5
    names = np.array(UPDATE_CODES)
    assert set(names[seen[0]]) == {"applied", "rejected", "skipped"}
    assert set(names[seen[1]]) == ({"applied", "rejected", "skipped", "reset"} if mode == "ogc" else {"off"})
    a, b = stats["single"].to_plain(), stats["batched"].to_plain()
    for key in ("a_n", "a_rejected", "b_n", "b_rejected"):
        assert a[key] == b[key], key
    for key in ("a_sum", "b_sum", "q"):
        np.testing.assert_allclose(a[key], b[key], rtol=1e-12, equal_nan=True, err_msg=key)
    if mode == "ogc":
        assert all(math.isfinite(q) for q in a["q"])
    else:
        assert a["b_n"] == [0] * 4 and all(math.isnan(q) for q in a["q"])


def test_tune_ogcd_finds_the_compass_noise_the_world_used_and_its_own_setting_is_the_replays(noisy_captures,
                                                                                              capsys):
    """ogcd's states carry the compass deviation, so what is left of a reading's error is the emulated
    compass's white noise (3.5 deg): the grid of compass_residual_std_deg must rank it first (one step)."""
    path = str(noisy_captures[0])
    lo, hi, n = 2.0, 5.0, 7
    step = (hi - lo) / (n - 1)
    rc = main(["-q", "tune", path, "--mode", "ogcd", "--vary", f"compass_residual_std_deg={lo}:{hi}:{n}",
               "--workers", "1", "--json", "--no-progress", "--top", str(n)])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["mode"] == "ogcd" and out["settings"] == n and out["failed"] == []
    ranking = out["ranking"]
    assert len(ranking) == n and [r["cost"] for r in ranking] == sorted(r["cost"] for r in ranking)
    best = out["best"]["compass_residual_std_deg"]
    assert abs(best - COMPASS_NOISE_DEG) <= step, [(r["setting"], r["cost"]) for r in ranking]
    # the config's own setting (compass_residual_std_deg 1.0) is the replay's own ogcd filter, tick by tick
    stream = decode_capture(path, default_config(), mode="ogcd", keep_records=True)
    mean_a, mean_b = _nis_means_of(stream.records)
    assert out["current"]["nis_a"]["mean"] == pytest.approx(mean_a, rel=1e-9)
    assert out["current"]["nis_b"]["mean"] == pytest.approx(mean_b, rel=1e-9)
    base = stepper_for(stream.config, "ogcd", [NoiseConfig()], stream.startup)
    assert isinstance(base, FilterStepper)  # block states: one single filter per setting
    compared = 0
    for inputs, rec in zip(stream.ticks, stream.records, strict=True):
        codes = base.step(inputs)
        if codes is None:
            continue
        for key, code, nis in (("A", codes[0][0], base.last_nis_a[0]), ("B", codes[1][0], base.last_nis_b[0])):
            assert UPDATE_CODES[code] == rec["updates"][key]
            if rec["nis"][key] is None:
                assert math.isnan(nis)
            else:
                assert nis == pytest.approx(rec["nis"][key], rel=1e-12), (inputs.index, key)
                compared += 1
    assert compared > 1000


@pytest.mark.parametrize("mode", ["oga", "bogus"])
def test_tune_mode_mistakes_are_one_line_and_exit_2(capsys, tmp_path, mode):
    (tmp_path / "a.pcapng").write_bytes(b"")  # never opened: the mistake is found while parsing
    with pytest.raises(SystemExit) as exc:
        main(["tune", str(tmp_path / "a.pcapng"), "--mode", mode, "--vary", "gyro_arw_rad_per_rtsec=0.001:0.002"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert f"argument --mode: invalid choice: '{mode}' (choose from 'og', 'ogc', 'ogcd')" in err[0]
