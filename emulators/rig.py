"""The emulated robot as a whole: one world, every device emulator, the in-process buses.

:class:`EmulatedRig` is what the ``emu:`` transports open. It builds, on one
clock::

    World (truth) --> PioneerEmulator  <--StreamPair-->  "emu:pioneer"   (P2OS bytes)
           |------> Cmps03Emulator (0x60) --+
           |------> Crs03Emulator --> Ads1115Emulator (0x48) --+--> EmulatedSMBus  "emu:i2c"
           |------> WorldAccelSource --> Adxl345Emulator (0x53) -+   (with ``accel``)
           |                     +--> CanAdcNode --> python-can virtual channel     "emu:can"
           |                     +--> GYROpac samples in the Pioneer's 0x98 packets

Every device is driven by the clock, so on a SimClock the whole rig advances in
lockstep with the bridge and is deterministic for a given seed.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from emulators.ads1115 import Ads1115Emulator
from emulators.adxl345 import Adxl345Emulator, WorldAccelSource
from emulators.can_adc_node import CanAdcNode
from emulators.cmps03 import Cmps03Emulator
from emulators.crs03 import Crs03Emulator
from emulators.i2c import EmulatedSMBus
from emulators.pioneer import PioneerEmulator
from emulators.stream import StreamPair
from emulators.world import FLOORS, NonSystematicErrors, SystematicErrors, World, WorldParams
from firmware_bridge.devices.crs03 import ADC10_5V
from firmware_bridge.devices.robot_params import model_params
from firmware_bridge.runtime.clock import Clock

__all__ = ["RigOptions", "EmulatedRig"]



@dataclass(frozen=True)
class RigOptions:
    """What can vary between emulated runs."""

    seed: int = 1
    #: "table1" (systematic errors drawn inside Table 1), "paper" (the paper's robot, world.PAPER_ERRORS),
    #: "table1-corner-K" (corner K of Table 1's box, 0..31) or "none"
    errors: str = "table1"
    nonsystematic: bool = True  # slip and bumps
    compass_noise_deg: float = 1.0  # white noise of one reading (assumption; CMPS03 accuracy 3-4 deg)
    gyro_noise_density_deg_s_rthz: float = 0.05
    gyro_bias_drift_rad_s_per_s: float = 0.0
    gyro_internal_rate_hz: float = 200.0
    can_rate_hz: float = 100.0
    can_enabled: bool = True
    gyropac_enabled: bool = True  # the Pioneer's own A/D samples the gyro for its GYROpac packets
    control_period_s: float = 0.01  # the emulated motor controller's loop
    #: the CRS03 steps computed when sampled instead of 200 clock events a second
    #: (None: lazy on a real clock, stepped on a SimClock, whose runs are pinned)
    gyro_lazy: bool | None = None
    systematic: SystematicErrors | None = None  # overrides `errors`
    compass_deviation: bool = True  # False: the compass's heading-dependent deviation off (its offset stays)
    world_overrides: dict[str, Any] = field(default_factory=dict)
    encoder_packets: bool = True  # False: the controller ignores ENCODER, as AMRISim does
    robot_model: str = "p2dx"  # the robot's SYNC2 subtype, CONFIGpac and SIP units
    robot_name: str = "FakeP2"  # the robot's name (SYNC2 reply, CONFIGpac)
    robot_serial: str = "FBEMU001"  # its serial number (CONFIGpac)
    #: an ADXL345 on the I2C bus ([accel] enabled): its address and the mounting point from the
    #: wheel-axis centre ([accel] lever_arm_m, x forward, y left, z up, metres)
    accel: bool = False
    accel_address: int = 0x53
    accel_lever_arm_m: tuple[float, ...] = (0.10, 0.0, 0.05)
    #: the floor's slip and bumps (emulators.world.FLOORS): "default" (today's), "slippery"
    floor: str = "default"

    def world_params(self) -> WorldParams:
        if self.errors not in ("table1", "none", "paper") and not self.errors.startswith("table1-corner-"):
            raise ValueError(f"errors must be 'table1', 'none', 'paper' or 'table1-corner-K', got {self.errors!r}")
        if self.floor not in FLOORS:
            raise ValueError(f"floor must be one of {', '.join(FLOORS)}, got {self.floor!r}")
        overrides = dict(self.world_overrides)  # another model's wheelbase (the p2dx/p3dx 357 mm stays as it was)
        if abs(model_params(self.robot_model).wheelbase_m - WorldParams().nominal_wheelbase_m) > 1e-3:
            overrides.setdefault("nominal_wheelbase_m", model_params(self.robot_model).wheelbase_m)
        if self.errors == "none":
            params = WorldParams(seed=self.seed, **overrides)
        else:  # table1, paper, table1-corner-K (WorldParams.paper checks K)
            params = WorldParams.paper(self.seed, errors=self.errors, **overrides)
        changes: dict[str, Any] = {}
        if self.systematic is not None:
            changes["systematic"] = self.systematic
        if not self.compass_deviation:
            from dataclasses import replace

            changes["systematic"] = replace(changes.get("systematic", params.systematic), compass_deviation_amp_deg=0.0,
                                            compass_deviation2_amp_deg=0.0)
        if not self.nonsystematic:
            changes["nonsystematic"] = NonSystematicErrors()
        elif self.floor != "default":
            changes["nonsystematic"] = FLOORS[self.floor]()
        if changes:
            from dataclasses import replace

            params = replace(params, **changes)
        return params


class _MeanYawRate:
    """The true body rotation rate a gyro senses: the mean over the time since the previous call.

    The gyro emulator asks for the rate once per internal step (5 ms at 200 Hz) and
    holds it over the next step. The world's instantaneous ``true_yaw_rate_rad_s`` is
    the wheel speeds over the true wheelbase (plus bumps): it misses the heading walk
    of wheel slip, which is white in distance and has no rate. A real gyro senses
    the body's rotation, slip included, so the gyro input is the difference of the
    true heading (which includes slip and bumps) over the last step::

        rate_k = (theta(t_k) - theta(t_{k-1})) / (t_k - t_{k-1})

    The integral of the gyro input then equals the true heading change exactly.
    (Before this, the emulated gyro did not see slip, so odometry and gyro agreed
    about a heading walk that the truth had and neither sensor saw: the filter,
    which models slip as seen by the gyro, was overconfident.)
    """

    def __init__(self, world: World, clock: Clock) -> None:
        self._world = world
        self._clock = clock
        self._t_s = clock.now()
        self._theta_rad = world.true_heading_rad()

    def __call__(self) -> float:
        t_s = self._clock.now()
        theta = self._world.true_heading_rad()
        dt = t_s - self._t_s
        if dt <= 0.0:
            return self._world.true_yaw_rate_rad_s()
        rate = (theta - self._theta_rad) / dt
        self._t_s, self._theta_rad = t_s, theta
        return rate

    def at(self, t_s: float) -> float:
        """The same for a step instant ``t_s`` in the recent past (a lazily stepped gyro):
        the world's heading there from its step history (``World.heading_at``)."""
        dt = t_s - self._t_s
        if dt <= 0.0:
            return self._world.true_yaw_rate_rad_s()
        theta = self._world.heading_at(t_s)
        rate = (theta - self._theta_rad) / dt
        self._t_s, self._theta_rad = t_s, theta
        return rate


class EmulatedRig:
    """The Pioneer-II with its CMPS03 and CRS03 (and an ADXL345 with ``accel``), in software."""

    def __init__(self, clock: Clock, options: RigOptions | None = None) -> None:
        self.clock = clock
        self.options = options or RigOptions()
        o = self.options
        lazy = (not clock.simulated) if o.gyro_lazy is None else o.gyro_lazy
        # real time: the controller steps the world every control period, so its own timer is only a
        # backstop (1 s: the record rows are the same); the lazy gyro reads headings after the fact
        self.world = World(o.world_params(), clock=clock, sync_period_s=None if clock.simulated else 1.0,
                           heading_history=256 if lazy else 0)
        gyro_err = self.world.gyro_error_params()
        self._gyro_input = _MeanYawRate(self.world, clock)
        self.gyro = Crs03Emulator(self._gyro_input, clock, scale_error=gyro_err.scale - 1.0,
                                  bias_rad_s=gyro_err.bias_rad_s, noise_density_deg_s_rthz=o.gyro_noise_density_deg_s_rthz,
                                  bias_drift_rad_s_per_s=o.gyro_bias_drift_rad_s_per_s,
                                  seed=o.seed * 7919 + 1, internal_rate_hz=o.gyro_internal_rate_hz,
                                  lazy=lazy, rate_at=self._gyro_input.at)
        # the world's compass errors live in the module (so its four-point calibration can act on them)
        s = self.world.params.systematic
        # the module's 10 Hz update runs on its own clock: a seeded phase against the host's 10 Hz polls
        # (in phase, every reading would be fresh; on a robot its age is anywhere in [0, 100 ms))
        phase_s = 0.1 * float(np.random.default_rng(np.random.SeedSequence(o.seed, spawn_key=(7,))).random())
        self.compass = Cmps03Emulator(self.world.true_bearing_deg, clock=clock, noise_deg=o.compass_noise_deg,
                                      first_sample_s=clock.now() + phase_s,
                                      seed=o.seed * 7919 + 2, offset_deg=s.compass_offset_deg,
                                      deviation_amp_deg=s.compass_deviation_amp_deg,
                                      deviation_phase_deg=s.compass_deviation_phase_deg,
                                      deviation2_amp_deg=s.compass_deviation2_amp_deg,
                                      deviation2_phase_deg=s.compass_deviation2_phase_deg)
        self.adc = Ads1115Emulator({0: self.gyro.voltage}, clock=clock, vdd_v=5.0)
        self.i2c = EmulatedSMBus(bus=1)
        self.i2c.attach(0x60, self.compass)
        self.i2c.attach(0x48, self.adc)
        self.accel: Adxl345Emulator | None = None
        if o.accel:
            # a small mounting tilt (roll, pitch) the driver does not know: gravity leaks into x and y
            src = WorldAccelSource(self.world, lever_arm_m=o.accel_lever_arm_m, tilt_rad=(0.003, -0.002))
            self.accel = Adxl345Emulator(src, clock=clock, noise_scale=1.0, moving=src.moving,
                                         vibration_m_s2=(0.05, 0.05, 0.1), seed=o.seed * 7919 + 3)
            self.i2c.attach(o.accel_address, self.accel)
        self.can_channel = f"emu-gyro-{uuid.uuid4().hex[:8]}"
        self.can_node = CanAdcNode(clock, self.gyro.voltage, channel=self.can_channel,
                                   rate_hz=o.can_rate_hz) if o.can_enabled else None
        self.pioneer = PioneerEmulator(clock, None, self.world, gyro_source=self._gyropac_samples,
                                      control_period_s=o.control_period_s, encoder_packets=o.encoder_packets,
                                      params=model_params(o.robot_model), subclass=o.robot_model,
                                      name=o.robot_name, serial=o.robot_serial)
        self._pipes: list[StreamPair] = []
        self._gyropac_buffer: list[tuple[int, int]] = []
        self._gyropac_timer = clock.call_every(0.025, self._sample_gyropac) if o.gyropac_enabled else None
        self.closed = False

    # -- GYROpac: the Pioneer's own 10-bit A/D samples the same gyro at 40 Hz -------------
    def _sample_gyropac(self) -> None:
        # wired as on P2OS robots: below 512 = counter-clockwise (P2OS-ROS ParseGyro)
        counts = ADC10_5V.max_code - ADC10_5V.volts_to_counts(self.gyro.voltage())
        self._gyropac_buffer.append((counts, 25))
        del self._gyropac_buffer[:-16]

    def _gyropac_samples(self) -> list[tuple[int, int]]:
        out, self._gyropac_buffer = self._gyropac_buffer, []
        return out

    # -- transports ---------------------------------------------------------------------
    def open_robot_stream(self) -> Any:
        """A fresh client connection to the robot emulator (the old one, if any, drops)."""
        pair = StreamPair(self.clock, "emu:pioneer")
        self._pipes.append(pair)
        del self._pipes[:-2]
        self.pioneer.attach(pair.device)
        return pair.host

    def disconnect_robot(self) -> None:
        """Unplug the robot cable: the current client stream raises TransportClosed."""
        if self._pipes:
            self._pipes[-1].disconnect()
            self.pioneer.client_dropped()

    def open_i2c(self) -> EmulatedSMBus:
        return self.i2c

    def open_can(self) -> Any:
        import can

        return can.Bus(interface="virtual", channel=self.can_channel)

    # -- truth ----------------------------------------------------------------------------
    def truth_pose(self) -> tuple[float, float, float]:
        self.world.sync()
        return self.world.x_m, self.world.y_m, self.world.theta_rad

    def true_calibration(self, compass_offset_deg: float | None = None) -> dict[str, float]:
        """The systematic errors in the filter's parameterisation (ikf-model.md), and the compass
        module's deviation now as ogcd's block (estimation/deviation.py): ``dev_b_rad`` .. ``dev_e_rad``
        in the compass's frame and, given the driver's offset (captured at the start heading),
        ``dev_a_rad``, that offset's error against the module's noise-free reading at the start."""
        import math

        from firmware_bridge.estimation.deviation import STATES, from_emulator

        s = self.world.params.systematic
        c = self.compass
        out = {"eps_r": s.eps_right, "eps_l": s.eps_left, "b_m": s.wheelbase_error_m,
               "eps_g": s.gyro_scale_error, "bias_g_rad_s": s.gyro_bias_rad_s}
        coefs = from_emulator(c.deviation_amp_deg, c.deviation_phase_deg, c.deviation2_amp_deg,
                              c.deviation2_phase_deg, offset_deg=c.offset_deg)
        a = math.nan
        if compass_offset_deg is not None:
            start = self.world.truth.as_array()[0, 3] if len(self.world.truth) else self.world.theta_rad
            bearing = (self.world.params.bearing_at_theta0_deg - math.degrees(start)) % 360.0
            reading = bearing + c.offset_deg + c.deviation_deg(bearing)
            a = math.radians(math.remainder(compass_offset_deg - reading, 360.0))
        lag = c.read_age_sum_s / c.read_age_n if c.read_age_n else math.nan  # the mean age of the samples read
        out.update(zip(STATES, (a, *coefs, lag)))
        return out

    def truth_now(self) -> Any:
        """The true state now (``emulators.world.TruthSample``): /ground_truth of the ROS outputs."""
        return self.world.truth_now()

    def truth_array(self) -> Any:
        """Ground truth so far, one row per world step: (t_s, x_m, y_m, theta_rad, ...)."""
        return self.world.truth.as_array()

    @property
    def bumps_applied(self) -> int:
        return self.world.bumps_applied

    @property
    def slip_episodes(self) -> int:
        return self.world.slip_episodes

    def bearing_at_start_deg(self) -> float:
        return self.world.params.bearing_at_theta0_deg

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self._gyropac_timer is not None:
            self._gyropac_timer.cancel()
        for part in (self.can_node, self.gyro, self.compass, self.adc, self.accel, self.pioneer, self.world):
            close = getattr(part, "close", None)
            if close is not None:
                close()
        for pair in self._pipes:
            pair.disconnect()
