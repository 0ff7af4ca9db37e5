"""A third-party-style CMPS03 driver, written only from the datasheet, runs unchanged on our emulator.

``ThirdPartyCmps03`` below is what a hobbyist writes (as python-cmps03 does): a
few plain smbus2 calls, ``smbus2.SMBus(1)`` opened by itself, byte reads of
registers 2 and 3 combined high byte first. We swap in EmulatedSMBus by
replacing ``smbus2.SMBus`` (drop-in), and also run it on the real smbus2 code
over the faked kernel; the driver's code is not touched.
"""

from __future__ import annotations

import pytest
import smbus2
from fake_i2c_kernel import FakeI2cKernel

from emulators.cmps03 import Cmps03Emulator
from emulators.i2c import EmulatedSMBus


class ThirdPartyCmps03:
    """From the CMPS03 datasheet: address 0xC0 (7-bit 0x60); reg 0 revision, 1 byte, 2-3 word."""

    def __init__(self, bus_number: int = 1, address: int = 0x60) -> None:
        self.bus = smbus2.SMBus(bus_number)
        self.address = address

    def software_revision(self) -> int:
        return self.bus.read_byte_data(self.address, 0)

    def bearing_255(self) -> int:
        return self.bus.read_byte_data(self.address, 1)

    def bearing_3599(self) -> float:
        high = self.bus.read_byte_data(self.address, 2)
        low = self.bus.read_byte_data(self.address, 3)
        return ((high << 8) + low) / 10.0

    def calibrate(self) -> None:
        self.bus.write_byte_data(self.address, 15, 255)

    def close(self) -> None:
        self.bus.close()


def _exercise(truth: dict[str, float], emu: Cmps03Emulator) -> None:
    drv = ThirdPartyCmps03()
    try:
        assert drv.software_revision() == 8
        assert drv.bearing_3599() == pytest.approx(345.0)
        assert drv.bearing_255() == 245  # 345 * 256 / 360 = 245.3
        truth["deg"] = 12.3
        assert drv.bearing_3599() == pytest.approx(12.3)
        for heading in (0.0, 90.0, 180.0, 270.0):
            truth["deg"] = heading
            drv.calibrate()
        assert emu.calibrated
    finally:
        drv.close()


def test_unmodified_driver_on_emulated_smbus(monkeypatch):
    truth = {"deg": 345.0}
    emu = Cmps03Emulator(bearing_deg=lambda: truth["deg"])
    bus = EmulatedSMBus(1)
    bus.attach(0x60, emu)
    monkeypatch.setattr(smbus2, "SMBus", lambda n=None, force=False: (bus.open(n), bus)[1])
    _exercise(truth, emu)


def test_unmodified_driver_on_real_smbus2_over_fake_kernel():
    truth = {"deg": 345.0}
    with FakeI2cKernel() as kernel:
        emu = Cmps03Emulator(bearing_deg=lambda: truth["deg"])
        kernel.bus(1).attach(0x60, emu)
        _exercise(truth, emu)
        assert kernel.open_fds == 0
