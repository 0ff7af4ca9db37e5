"""Route logic of the missions, driven on a SimClock against a simple command sink.

The sink stands in for ``PioneerRobot``: it integrates the commanded VEL/RVEL
with acceleration limits (the P2 defaults, 300 mm/s^2 and 100 deg/s^2) into a
RobotStatus stream every 100 ms, with the heading wrapped into [0, 2 pi) as a
12-bit SIP heading is. Its pose is the "odometry" the mission closes the loop on.
"""

from __future__ import annotations

import math

import pytest

from firmware_bridge.devices.samples import RobotStatus
from firmware_bridge.errors import TransportClosed
from firmware_bridge.runtime.clock import SimClock
from firmware_bridge.runtime.missions import (
    DriveLimits,
    RouteMission,
    Straight,
    Turn,
    make_mission,
    register_route,
    route_names,
    route_segments,
)


class CommandSink:
    def __init__(self, clock: SimClock, *, x0_m: float = 0.0, y0_m: float = 0.0, theta0_rad: float = 0.0,
                 accel_m_s2: float = 0.3, rot_accel_deg_s2: float = 100.0, wheelbase_m: float = 0.357) -> None:
        self.clock = clock
        self.x, self.y, self.theta = x0_m, y0_m, theta0_rad
        self.v = self.w = 0.0
        self.v_cmd = self.w_cmd = 0.0
        self.accel, self.rot_accel = accel_m_s2, math.radians(rot_accel_deg_s2)
        self.wheelbase_m = wheelbase_m
        self.motors_on = False
        self.latest_status: RobotStatus | None = None
        self.commands: list[tuple[float, str, int | None]] = []
        self.trace: list[tuple[float, float, float]] = []
        self.silent = False  # link lost: no statuses
        self.fail_next_vel = 0
        self.counter = 0
        self._timers = [clock.call_every(0.01, self._step), clock.call_every(0.1, self._sip)]

    def close(self) -> None:
        for timer in self._timers:
            timer.cancel()

    # -- the driver API a mission uses --------------------------------------------------
    def enable_motors(self, on: bool) -> None:
        self.motors_on = on
        self.commands.append((self.clock.now(), "enable", int(on)))

    def vel(self, mm_s: int) -> None:
        if not isinstance(mm_s, int):
            raise TypeError("VEL takes an integer mm/s")
        if self.fail_next_vel:
            self.fail_next_vel -= 1
            raise TransportClosed("peer hung up", port="sink")
        self.v_cmd = mm_s / 1000.0
        self.commands.append((self.clock.now(), "vel", mm_s))

    def rvel(self, deg_s: int) -> None:
        if not isinstance(deg_s, int):
            raise TypeError("RVEL takes an integer deg/s")
        self.w_cmd = math.radians(deg_s)
        self.commands.append((self.clock.now(), "rvel", deg_s))

    def stop(self) -> None:
        self.v_cmd = self.w_cmd = 0.0
        self.commands.append((self.clock.now(), "stop", None))

    # -- the controller ---------------------------------------------------------------
    def _step(self) -> None:
        dt = 0.01
        v_target = self.v_cmd if self.motors_on else 0.0
        w_target = self.w_cmd if self.motors_on else 0.0
        self.v += max(-self.accel * dt, min(self.accel * dt, v_target - self.v))
        self.w += max(-self.rot_accel * dt, min(self.rot_accel * dt, w_target - self.w))
        mid = self.theta + 0.5 * self.w * dt
        self.x += self.v * dt * math.cos(mid)
        self.y += self.v * dt * math.sin(mid)
        self.theta += self.w * dt
        self.trace.append((self.x, self.y, self.theta))

    def _sip(self) -> None:
        if self.silent:
            return
        self.counter += 1
        half = 0.5 * self.w * self.wheelbase_m
        self.latest_status = RobotStatus(
            t_s=self.clock.now(), moving=abs(self.v) > 0 or abs(self.w) > 0, x_m=self.x, y_m=self.y,
            theta_rad=self.theta % (2 * math.pi), left_vel_m_s=self.v - half, right_vel_m_s=self.v + half,
            battery_v=12.5, motors_on=self.motors_on, stall_left=False, stall_right=False, bumpers_front=0,
            bumpers_rear=0, sonar_m={}, counter=self.counter)


def drive(mission: RouteMission, sink: CommandSink, clock: SimClock, timeout_s: float,
          every_s: float = 0.05) -> float:
    """Run the mission like a user program's loop; return the time it took."""
    t0 = clock.now()
    mission.start(sink, t0)
    state = {"done": False}

    def tick() -> None:
        if not state["done"]:
            state["done"] = mission.update(clock.now(), sink.latest_status)

    handle = clock.call_every(every_s, tick)
    finished = clock.run_until(lambda: state["done"], timeout_s)
    handle.cancel()
    sink.close()
    assert finished, f"{mission.name} not done after {timeout_s} s (segment {mission.segment_index})"
    return clock.now() - t0


def heading_error_deg(theta_rad: float, target_rad: float = 0.0) -> float:
    return abs(math.degrees((theta_rad - target_rad + math.pi) % (2 * math.pi) - math.pi))


def min_distance(trace: list[tuple[float, float, float]], point: tuple[float, float]) -> float:
    return min(math.hypot(x - point[0], y - point[1]) for x, y, _ in trace)


# -- routes ---------------------------------------------------------------------------
def test_rectangle_returns_to_the_start_counter_clockwise(sim_clock: SimClock) -> None:
    sink = CommandSink(sim_clock)
    mission = make_mission("rectangle")
    elapsed = drive(mission, sink, sim_clock, timeout_s=200.0)
    assert math.hypot(sink.x, sink.y) < 0.01
    assert heading_error_deg(sink.theta) < 0.5
    assert sink.theta == pytest.approx(2 * math.pi, abs=0.01)  # one full CCW turn in total
    for corner in [(2.5, 0.0), (2.5, 2.0), (0.0, 2.0)]:  # counter-clockwise: +x first, then +y
        assert min_distance(sink.trace, corner) < 0.02, corner
    assert max(abs(y) for x, y, _ in sink.trace if 0.3 < x < 2.2 and y < 1.0) < 0.01  # straight first leg
    vels = [value for _, name, value in sink.commands if name == "vel"]
    assert max(vels) == 200  # the paper's 0.2 m/s, and no faster
    assert max(abs(sink_v) for sink_v in vels) <= 200
    # 9 m at 0.2 m/s is 45 s, plus four 90 deg turns and the slow approaches
    assert 45.0 < elapsed < 90.0
    assert sink.commands[0][1] == "enable"
    assert [name for _, name, _ in sink.commands][-1] == "stop"
    assert abs(sink.v) < 1e-9 and abs(sink.w) < 1e-9


def test_rectangle_two_laps_from_an_arbitrary_start_pose(sim_clock: SimClock) -> None:
    sink = CommandSink(sim_clock, x0_m=1.0, y0_m=-2.0, theta0_rad=math.radians(30.0))
    mission = make_mission("rectangle", laps=2)
    drive(mission, sink, sim_clock, timeout_s=400.0)
    assert math.hypot(sink.x - 1.0, sink.y + 2.0) < 0.01
    assert heading_error_deg(sink.theta, math.radians(30.0)) < 0.5
    # the first corner lies 2.5 m along the start heading
    corner = (1.0 + 2.5 * math.cos(math.radians(30)), -2.0 + 2.5 * math.sin(math.radians(30)))
    assert min_distance(sink.trace, corner) < 0.02
    assert sink.theta == pytest.approx(math.radians(30.0) + 4 * math.pi, abs=0.02)


@pytest.mark.parametrize("route, corners", [
    ("umbmark-cw", [(4.0, 0.0), (4.0, -4.0), (0.0, -4.0)]),
    ("umbmark-ccw", [(4.0, 0.0), (4.0, 4.0), (0.0, 4.0)]),
])
def test_umbmark_squares(sim_clock: SimClock, route: str, corners: list[tuple[float, float]]) -> None:
    sink = CommandSink(sim_clock)
    drive(make_mission(route), sink, sim_clock, timeout_s=200.0)
    for corner in corners:
        assert min_distance(sink.trace, corner) < 0.02, corner
    assert math.hypot(sink.x, sink.y) < 0.01
    assert heading_error_deg(sink.theta) < 0.5
    turned = 2 * math.pi if route.endswith("ccw") else -2 * math.pi
    assert sink.theta == pytest.approx(turned, abs=0.01)


def test_figure_eight_follows_both_circles(sim_clock: SimClock) -> None:
    radius = 1.0
    sink = CommandSink(sim_clock)
    drive(make_mission("figure-eight", radius_m=radius), sink, sim_clock, timeout_s=200.0)
    assert min_distance(sink.trace, (0.0, 2 * radius)) < 0.03  # top of the left circle
    assert min_distance(sink.trace, (0.0, -2 * radius)) < 0.03  # bottom of the right circle
    assert min_distance(sink.trace, (radius, radius)) < 0.03 and min_distance(sink.trace, (-radius, -radius)) < 0.03
    # every point lies on one of the two circles (centres (0, +-R))
    worst = max(min(abs(math.hypot(x, y - radius) - radius), abs(math.hypot(x, y + radius) - radius))
                for x, y, _ in sink.trace)
    assert worst < 0.03
    assert math.hypot(sink.x, sink.y) < 0.01
    assert heading_error_deg(sink.theta) < 1.0


def test_random_route_is_seeded_and_bounded(sim_clock: SimClock) -> None:
    segs = route_segments("random", seed=5, segments=12, half_size_m=1.5)
    assert segs == route_segments("random", seed=5, segments=12, half_size_m=1.5)
    assert segs != route_segments("random", seed=6, segments=12, half_size_m=1.5)
    assert sum(isinstance(s, Straight) for s in segs) == 12
    sink = CommandSink(sim_clock)
    drive(RouteMission("random", segs), sink, sim_clock, timeout_s=600.0)
    assert max(max(abs(x), abs(y)) for x, y, _ in sink.trace) < 1.5 + 0.03
    # the robot drove the planned total distance
    travelled = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(sink.trace, sink.trace[1:]))
    planned = sum(s.distance_m for s in segs if isinstance(s, Straight))
    assert travelled == pytest.approx(planned, abs=0.05)


def test_random_mission_commands_are_deterministic() -> None:
    runs = []
    for _ in range(2):
        clock = SimClock()
        sink = CommandSink(clock)
        drive(make_mission("random", seed=3, segments=6), sink, clock, timeout_s=600.0)
        runs.append(sink.commands)
    assert runs[0] == runs[1]
    assert len(runs[0]) > 20


def test_idle_stands_still_for_its_duration(sim_clock: SimClock) -> None:
    sink = CommandSink(sim_clock)
    elapsed = drive(make_mission("idle", duration_s=5.0), sink, sim_clock, timeout_s=20.0)
    assert 5.0 <= elapsed < 6.0
    assert (sink.x, sink.y, sink.theta) == (0.0, 0.0, 0.0)
    assert all(value in (0, 1, None) for _, _, value in sink.commands)


# -- faults ---------------------------------------------------------------------------
def test_link_lost_holds_then_resumes(sim_clock: SimClock) -> None:
    sink = CommandSink(sim_clock)
    mission = make_mission("rectangle")
    gap = {"commands_at_stop": None}

    def lose_link() -> None:
        sink.silent = True

    def check_and_restore() -> None:
        during = [c for c in sink.commands if 10.0 <= c[0] <= 13.0]
        gap["commands_at_stop"] = during
        sink.silent = False

    sim_clock.call_at(10.0, lose_link)
    sim_clock.call_at(13.0, check_and_restore)
    drive(mission, sink, sim_clock, timeout_s=200.0)
    during = gap["commands_at_stop"]
    names = [name for _, name, _ in during]
    assert names.count("stop") == 1 and names[-1] == "stop"  # one STOP, then silence while holding
    t_stop = during[-1][0]
    assert t_stop <= 10.0 + 0.5 + 0.1  # within the staleness limit of the last status (t <= 10.0)
    assert all(t < 10.5 for t, _, _ in during[:-1])  # commands before it answered fresh statuses
    assert mission.holds == 1
    assert math.hypot(sink.x, sink.y) < 0.01 and heading_error_deg(sink.theta) < 0.5


def test_no_status_at_all_never_moves(sim_clock: SimClock) -> None:
    sink = CommandSink(sim_clock)
    sink.silent = True
    mission = make_mission("rectangle")
    mission.start(sink, 0.0)
    for _ in range(1, 50):
        sim_clock.advance(0.1)
        assert mission.update(sim_clock.now(), sink.latest_status) is False
    assert sink.v_cmd == 0.0 and [c[1] for c in sink.commands] == ["enable"]
    assert mission.holds == 0
    sink.close()


def test_command_errors_are_held_not_raised(sim_clock: SimClock) -> None:
    sink = CommandSink(sim_clock)
    sink.fail_next_vel = 3
    mission = make_mission("umbmark-ccw", side_m=1.0)
    drive(mission, sink, sim_clock, timeout_s=100.0)
    assert math.hypot(sink.x, sink.y) < 0.01


def test_full_turns_are_not_wrapped_away(sim_clock: SimClock) -> None:
    sink = CommandSink(sim_clock)
    drive(RouteMission("spin", [Turn(2 * math.pi + math.pi / 2)]), sink, sim_clock, timeout_s=60.0)
    assert sink.theta == pytest.approx(2.5 * math.pi, abs=math.radians(0.5))


# -- registry and arguments -----------------------------------------------------------
def test_registry_names_and_errors() -> None:
    assert set(route_names()) >= {"rectangle", "umbmark-cw", "umbmark-ccw", "figure-eight", "random", "idle"}
    with pytest.raises(ValueError, match="valid: .*rectangle"):
        make_mission("hexagon")
    with pytest.raises(ValueError, match="laps"):
        make_mission("rectangle", lapz=2)
    with pytest.raises(ValueError, match="laps"):
        make_mission("rectangle", laps=0)
    with pytest.raises(ValueError, match="already registered"):
        register_route("rectangle")(lambda: [])
    with pytest.raises(ValueError):
        Straight(-1.0)
    with pytest.raises(ValueError):
        DriveLimits(speed_m_s=0.1, approach_speed_m_s=0.2)


def test_rectangle_segments_match_the_paper() -> None:
    segs = route_segments("rectangle")
    assert segs == [Straight(2.5), Turn(math.pi / 2), Straight(2.0), Turn(math.pi / 2)] * 2


# -- integration: the real driver and the P2OS emulator on a shared World --------------
@pytest.mark.slow
@pytest.mark.parametrize("systematic_seed", [None, 3])
def test_rectangle_through_pioneer_robot_and_emulator(systematic_seed: int | None) -> None:
    pioneer = pytest.importorskip("firmware_bridge.devices.pioneer")
    from emulators.pioneer import PioneerEmulator
    from emulators.stream import StreamPair
    from emulators.world import NonSystematicErrors, World, WorldParams

    clock = SimClock()
    if systematic_seed is None:
        params = WorldParams()
    else:  # Table 1 systematic errors, no random ones: the end point is deterministic
        params = WorldParams.paper(systematic_seed, nonsystematic=NonSystematicErrors())
    world = World(params, clock=clock)
    pair = StreamPair(clock, "pioneer")
    emulator = PioneerEmulator(clock, pair.device, world)
    robot = pioneer.PioneerRobot(pair.host, clock)
    try:
        robot.connect(timeout_s=10.0)
        mission = make_mission("rectangle")
        mission.start(robot, clock.now())
        state = {"done": False}

        def tick() -> None:
            robot.service()
            if not state["done"]:
                state["done"] = mission.update(clock.now(), robot.latest_status)

        handle = clock.call_every(0.02, tick)
        assert clock.run_until(lambda: state["done"], 200.0), f"stuck in segment {mission.segment_index}"
        handle.cancel()
        status = robot.latest_status
        truth = world.truth_now()
    finally:
        robot.close()
        emulator.close()
        world.close()
    # the loop closes on the controller's odometry ...
    assert math.hypot(status.x_m, status.y_m) < 0.01
    assert heading_error_deg(status.theta_rad) < 0.5
    # ... so the truth is off by the odometry error: nothing without errors, tens of cm at most with Table 1
    error_m = math.hypot(truth.x_m, truth.y_m)
    if systematic_seed is None:
        assert error_m < 0.01
        assert heading_error_deg(truth.theta_rad) < 0.5
    else:
        assert 0.02 < error_m < 0.4
        assert heading_error_deg(truth.theta_rad) > 1.0
    # the truth went round the rectangle counter-clockwise (y grew on the second leg)
    rows = world.truth.as_array()
    assert rows[:, 2].max() > 1.8 and rows[:, 1].max() > 2.3
