"""``simulate --floor slippery``: slip episodes and bumps several times today's; the default floor unchanged."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from emulators.rig import RigOptions
from emulators.world import FLOORS, NonSystematicErrors, World, WorldParams
from firmware_bridge import cli
from firmware_bridge.runtime.simulate import RunSpec, simulate_run


def _drive(ns: NonSystematicErrors, seed: int, distance_m: float = 9.0, v_m_s: float = 0.2) -> World:
    """Straight ahead for ``distance_m`` (the rectangle's perimeter) in 10 ms steps."""
    w = World(WorldParams(seed=seed, nonsystematic=ns))
    w.set_wheel_speeds(v_m_s, v_m_s)
    for k in range(1, round(distance_m / v_m_s / 0.01) + 1):
        w.step_to(0.01 * k)
    return w


def _slip(w: World) -> tuple[float, float]:
    """(common, differential) slip: ground travel minus rotation, mean of the wheels and right - left."""
    left, right = w.ground_left_m - w.travel_left_m, w.ground_right_m - w.travel_right_m
    return 0.5 * (left + right), right - left


def test_the_cli_offers_the_worlds_floors():
    assert cli.FLOOR_NAMES == tuple(FLOORS)
    assert FLOORS["default"]() == NonSystematicErrors.typical()
    assert RigOptions(seed=4).world_params() == RigOptions(seed=4, floor="default").world_params()
    assert RigOptions(seed=4).world_params().nonsystematic == NonSystematicErrors.typical()
    assert RigOptions(seed=4, floor="slippery").world_params().nonsystematic == NonSystematicErrors.slippery()
    with pytest.raises(ValueError, match="floor must be one of default, slippery"):
        RigOptions(floor="ice").world_params()


def test_slip_episodes_leave_the_other_random_draws_as_they_were():
    # episodes that lose nothing: the same truth, bit for bit, as no episodes (their own random stream)
    base = NonSystematicErrors.typical()
    zero_loss = dataclasses.replace(base, slip_episode_rate_per_m=0.5, slip_episode_length_m=0.3)
    a, b = _drive(base, 7), _drive(zero_loss, 7)
    assert b.slip_episodes > 0 and a.slip_episodes == 0
    assert (a.x_m, a.y_m, a.theta_rad, a.bumps_applied) == (b.x_m, b.y_m, b.theta_rad, b.bumps_applied)
    assert np.array_equal(a.truth.as_array(), b.truth.as_array())


def test_an_episode_loses_its_fraction_of_the_rotation():
    ns = NonSystematicErrors(slip_episode_rate_per_m=0.3, slip_episode_length_m=0.25, slip_episode_loss_mean=0.1)
    w = _drive(ns, 3, distance_m=20.0)
    common, diff = _slip(w)
    assert w.slip_episodes >= 2
    # each whole episode: 10 % of 0.25 m of rotation not travelled, both wheels alike; the last may be cut short
    assert -w.slip_episodes * 0.025 - 1e-9 <= common <= -(w.slip_episodes - 1) * 0.025 + 1e-9
    assert abs(diff) < 1e-12
    assert w.encoder_ticks()[0] == round(w.travel_left_m * w.ticks_per_m)  # encoders count the rotation


def test_the_slippery_floor_slips_several_times_more_than_todays():
    seeds = range(1, 31)
    today = np.array([_slip(_drive(NonSystematicErrors.typical(), s)) for s in seeds])
    slippery_worlds = [_drive(NonSystematicErrors.slippery(), s) for s in seeds]
    slippery = np.array([_slip(w) for w in slippery_worlds])
    rms = lambda a: float(np.sqrt(np.mean(a ** 2)))  # noqa: E731
    # along the track (common): today's white slip is 1 mm/sqrt(m) per wheel, 2.1 mm over 9 m
    assert rms(slippery[:, 0]) > 5 * rms(today[:, 0])
    assert np.mean(slippery[:, 0]) < -0.01  # the wheels lose travel: the encoders over-count
    assert rms(slippery[:, 1]) > 1.3 * rms(today[:, 1])  # the heading walk (the gyro sees it)
    # bumps: 0.1 per metre against 0.02 (Poisson counts over 30 x 9 m)
    bumps = sum(w.bumps_applied for w in slippery_worlds)
    assert 0.1 * 270 - 3 * math.sqrt(27) < bumps < 0.1 * 270 + 3 * math.sqrt(27)
    episodes = sum(w.slip_episodes for w in slippery_worlds)
    assert 1.3 * 30 < episodes < 2.1 * 30  # 0.2 per m between episodes of 0.25 m: about 1.7 per 9 m


def test_bad_floor_is_one_line_and_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["simulate", "--floor", "ice"])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--floor" in err[0] and "ice" in err[0]
    with pytest.raises(SystemExit) as info:
        cli.main(["simulate", "--floor", "slippery", "--no-slip"])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--no-slip" in err[0]


def test_simulate_floor_slippery_reaches_the_world(capsys):
    assert cli.main(["-q", "simulate", "--floor", "slippery", "--modes", "odometry", "--json", "--no-progress",
                     "--workers", "1"]) == 0
    summary = json.loads(capsys.readouterr().out)
    direct = simulate_run(RunSpec(seed=1, modes=("odometry",), floor="slippery"))
    assert direct.counts["slip_episodes"] > 0 and direct.counts["bumps"] > 0
    assert summary["modes"]["odometry"]["final_error_m"]["median"] == direct.metrics["odometry"]["final_error_m"]


def test_the_filters_slip_figures_carry_the_episodes_loss_over_a_lap():
    """``slip_fraction_figures``: a Gauss-Markov fraction with that std and length gives the summed loss over
    a distance D the variance 2 std^2 L D; measured on the world's own episode process (9 m windows, 400 of
    them, at 1 m/s so that it is quick; no white slip or bumps)."""
    ns = dataclasses.replace(NonSystematicErrors.slippery(), slip_var_m2_per_m=0.0, bump_rate_per_m=0.0)
    std, length = ns.slip_fraction_figures()
    assert std == pytest.approx(math.sqrt(0.25 / 5.25 * (0.05 ** 2 + 0.025 ** 2))) and length == 0.125
    assert NonSystematicErrors.typical().slip_fraction_figures() == (0.0, 0.0)
    w = World(WorldParams(seed=5, nonsystematic=ns))
    w.set_wheel_speeds(1.0, 1.0)
    losses, before, k = [], 0.0, 0
    for _ in range(400):
        for _ in range(180):
            k += 1
            w.step_to(0.05 * k)
        common = 0.5 * ((w.ground_left_m - w.travel_left_m) + (w.ground_right_m - w.travel_right_m))
        losses.append(common - before)
        before = common
    assert w.slip_episodes > 500
    assert 0.75 < float(np.var(losses)) / (2 * std ** 2 * length * 9.0) < 1.33


def test_simulate_tells_the_filter_the_floors_slip_for_the_accelerometer_modes():
    from firmware_bridge.config import default_config
    from firmware_bridge.runtime.simulate import floor_filter_noise, simulation_config

    told = floor_filter_noise("slippery")
    ns = NonSystematicErrors.slippery()  # the held slip model: the floor's own figures, as they are
    assert told == {"accel_slip_rate_per_m": ns.slip_episode_rate_per_m, "accel_slip_length_m": ns.slip_episode_length_m,
                    "accel_slip_loss_mean": ns.slip_episode_loss_mean, "accel_slip_loss_std": ns.slip_episode_loss_sigma}
    assert floor_filter_noise("default") == {}
    assert simulation_config(RunSpec(modes=("ogc", "ogca"), floor="slippery")).filter.noise == told
    assert simulation_config(RunSpec(modes=("ogc", "ogca"))).filter.noise == {}  # today's floor: no slip state
    assert simulation_config(RunSpec(modes=("ogc",), floor="slippery")).filter.noise == {}  # no update C
    cfg = default_config()
    cfg = cfg.replace(filter=dataclasses.replace(cfg.filter, noise={"accel_slip_rate_per_m": 0.0}))
    mine = simulation_config(RunSpec(modes=("ogca",), floor="slippery", config=cfg)).filter.noise
    assert mine == {**told, "accel_slip_rate_per_m": 0.0}  # the config's wins
    # a config that chose the Gauss-Markov model of the slip is told none of the held model's figures
    # (the two models together are refused: tests/test_config.py)
    cfg = cfg.replace(filter=dataclasses.replace(cfg.filter, noise={"accel_slip_std": 0.0122}))
    assert simulation_config(RunSpec(modes=("ogca",), floor="slippery", config=cfg)).filter.noise == {
        "accel_slip_std": 0.0122}
