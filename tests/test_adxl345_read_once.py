"""The ADXL345 driver stepped one recorded read at a time (replay) gives what the live driver gave.

A live driver on the emulator runs its reader (``service()``: start once the part answers, then
drain the FIFO) through a bus that records every read with its register and time, with the faults
of a bad day on the way (absent at first, a NACK burst, a brown-out, garbage). A second driver,
on the replay's bus (``capture.replay.ReplayI2cBus``) and a clock set to each read's time, gets
``read_once()`` once per recorded read, as a replay of the capture calls it: the same samples,
the same counters.
"""

from __future__ import annotations

import errno

from emulators.adxl345 import Adxl345Emulator
from emulators.i2c import EmulatedSMBus
from firmware_bridge.capture.replay import ReplayI2cBus
from firmware_bridge.devices.adxl345 import Adxl345
from firmware_bridge.runtime.clock import SimClock

A = 0x53
G = 9.80665


class Recording:
    """An smbus2-shaped bus in front of another that logs each read (time, register, data or errno)."""

    def __init__(self, bus, clock):
        self.bus, self.clock, self.log = bus, clock, []

    def _read(self, fn, register, *args):
        try:
            data = fn(A, register, *args)
        except OSError as exc:
            self.log.append((self.clock.now_ns(), register, exc.errno))
            raise
        self.log.append((self.clock.now_ns(), register, bytes(data) if isinstance(data, list) else bytes([data])))
        return data

    def read_byte_data(self, address, register, force=None):
        return self._read(self.bus.read_byte_data, register)

    def read_i2c_block_data(self, address, register, length, force=None):
        return self._read(self.bus.read_i2c_block_data, register, length)

    def write_byte_data(self, address, register, value, force=None):
        return self.bus.write_byte_data(address, register, value)

    def write_i2c_block_data(self, address, register, data, force=None):
        return self.bus.write_i2c_block_data(address, register, data)


def test_read_by_read_replay_gives_the_live_samples_and_counters():
    clock = SimClock()
    bus = EmulatedSMBus(1)
    emu = Adxl345Emulator(lambda: (0.1 * clock.now() % 1.0, -0.2, G), clock=clock, noise_scale=1.0, seed=4)
    rec = Recording(bus, clock)
    live = Adxl345(rec, clock, range_g=4, stale_after_s=0.3)
    got = []
    for k in range(400):  # 8 s of the station's 50 Hz reader
        if k == 25:
            bus.attach(A, emu)  # absent for the first half second: start() retried with back-off
        if k == 100:
            bus.fail_next(A, errno.EIO, 3)
        if k == 150:
            emu.power_cycle()  # a brown-out: configured again once the FIFO stays empty
        if k == 250:
            emu.garbage = True
        if k == 270:
            emu.garbage = False
        clock.advance(0.02)
        got += live.service()
    emu.close()
    assert live.started and live.stats["start_failed"] > 0 and live.stats["reconfigured"] == 1
    assert live.stats["bad_data"] > 0 and len(got) > 500

    replay_clock = SimClock()
    rbus = ReplayI2cBus()
    again = Adxl345(rbus, replay_clock, range_g=4, stale_after_s=0.3)
    replayed = []
    for t_ns, register, data in rec.log:
        if t_ns > replay_clock.now_ns():
            replay_clock.advance_ns(t_ns - replay_clock.now_ns())
        rbus.record_write(A, bytes([register]))
        rbus.record_read(A, data)
        replayed += again.read_once()
    assert replayed == got
    assert again.stats == live.stats and rbus.mismatches == 0 and rbus.unused == 0
