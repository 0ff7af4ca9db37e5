"""The smbus2 backend over the faked kernel boundary, and EmulatedSMBus semantics."""

from __future__ import annotations

import errno

import pytest
import smbus2
from fake_i2c_kernel import FakeI2cKernel

from emulators.i2c import BusMessage, EmulatedSMBus, I2cDevice
from firmware_bridge.errors import (
    BusError,
    BusTimeout,
    DeviceNotResponding,
    PortNotFound,
    PortPermission,
    TransportClosed,
    UnknownBackend,
)
from firmware_bridge.transport import open_i2c
from firmware_bridge.transport.i2c import I2cBus, Smbus2Bus, i2c_read_msg, i2c_write_msg


class RegisterFile(I2cDevice):
    """A plain 256-byte register file with auto-increment, for the bus semantics."""

    def __init__(self) -> None:
        super().__init__()
        self.regs = bytearray(range(256))
        self.ptr = 0
        self.writes: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.writes.append(bytes(data))
        if data:
            self.ptr = data[0]
            for b in data[1:]:
                self.regs[self.ptr] = b
                self.ptr = (self.ptr + 1) & 0xFF

    def read(self, n: int) -> bytes:
        out = bytes(self.regs[(self.ptr + i) & 0xFF] for i in range(n))
        self.ptr = (self.ptr + n) & 0xFF
        return out


@pytest.fixture
def kernel():
    with FakeI2cKernel() as k:
        yield k


@pytest.fixture
def regfile(kernel) -> RegisterFile:
    dev = RegisterFile()
    kernel.bus(1).attach(0x50, dev)
    return dev


def test_real_smbus2_reads_correct_bytes(kernel, regfile):
    regfile.regs[0x10:0x14] = bytes([0xDE, 0xAD, 0xBE, 0xEF])
    with open_i2c("i2c:1") as bus:
        assert isinstance(bus, Smbus2Bus) and isinstance(bus, I2cBus)
        assert bus.read_byte_data(0x50, 0x10) == 0xDE
        assert bus.read_i2c_block_data(0x50, 0x10, 4) == [0xDE, 0xAD, 0xBE, 0xEF]
        # SMBus word = low byte first: regs 0x10,0x11 = DE AD -> 0xADDE
        assert bus.read_word_data(0x50, 0x10) == 0xADDE
        bus.write_word_data(0x50, 0x20, 0x1234)
        assert regfile.regs[0x20:0x22] == bytes([0x34, 0x12])
        bus.write_i2c_block_data(0x50, 0x30, [1, 2, 3])
        assert regfile.writes[-1] == bytes([0x30, 1, 2, 3])
        bus.write_byte(0x50, 0x40)
        assert bus.read_byte(0x50) == 0x40  # pointer set by the write, then read
        w, r = i2c_write_msg(0x50, [0x12]), i2c_read_msg(0x50, 2)
        bus.i2c_rdwr(w, r)
        assert list(r) == [0xBE, 0xEF]
        bus.write_quick(0x50)
        assert regfile.writes[-1] == b""
    assert kernel.open_fds == 0


def test_smbus_calls_map_to_the_documented_messages(kernel, regfile):
    seen: list[BusMessage] = []
    kernel.bus(1).add_observer(seen.append)
    with smbus2.SMBus(1) as real:
        real.read_byte_data(0x50, 2)
        real.write_byte_data(0x50, 3, 0xAA)
        real.read_i2c_block_data(0x50, 4, 3)
    shape = [(m.is_read, m.data if not m.is_read else len(m.data)) for m in seen]
    assert shape == [(False, b"\x02"), (True, 1), (False, b"\x03\xaa"), (False, b"\x04"), (True, 3)]
    assert all(m.address == 0x50 and m.bus == 1 and m.errno is None for m in seen)


@pytest.mark.parametrize(("code", "exc_type"), [
    (errno.EREMOTEIO, DeviceNotResponding),
    (errno.ENXIO, DeviceNotResponding),
    (errno.EIO, BusError),
    (errno.ETIMEDOUT, BusTimeout),
])
def test_every_transaction_errno_is_translated_naming_bus_and_address(kernel, regfile, code, exc_type):
    kernel.bus(1).fail_next(0x50, code)
    with open_i2c("i2c:/dev/i2c-1") as bus:
        with pytest.raises(exc_type) as info:
            bus.read_i2c_block_data(0x50, 0, 2)
        assert info.value.errno == code
        assert "/dev/i2c-1" in str(info.value) and "0x50" in str(info.value)
        assert bus.read_byte_data(0x50, 7) == 7  # the fault was one-shot


def test_absent_device_is_device_not_responding(kernel):
    with open_i2c("i2c:1") as bus:
        with pytest.raises(DeviceNotResponding, match="0x60") as info:
            bus.read_byte_data(0x60, 0)
        assert info.value.address == 0x60 and "/dev/i2c-1" in str(info.value)


def test_missing_bus_and_permission(kernel):
    with pytest.raises(PortNotFound, match="/dev/i2c-7"):
        open_i2c("i2c:7")
    kernel.denied.add(1)
    with pytest.raises(PortPermission, match="/dev/i2c-1"):
        open_i2c("i2c:1")


def test_unplugged_bus_and_closed_bus(kernel, regfile):
    bus = open_i2c("i2c:1")
    kernel.remove_bus(1)
    with pytest.raises(DeviceNotResponding, match="/dev/i2c-1"):  # ENODEV
        bus.read_byte(0x50)
    bus.close()
    bus.close()  # idempotent
    with pytest.raises(TransportClosed):
        bus.read_byte(0x50)


def test_url_options_are_checked(kernel):
    with pytest.raises(UnknownBackend, match="valid: force"):
        open_i2c("i2c:1?speed=400000")
    with pytest.raises(UnknownBackend):
        open_i2c("i2c:one")
    with open_i2c("i2c:1?force=0") as bus, pytest.raises(DeviceNotResponding):
        bus.read_byte(0x22)
    requests = [req for _, req in kernel.ioctl_log]
    assert smbus2.smbus2.I2C_SLAVE in requests and smbus2.smbus2.I2C_SLAVE_FORCE not in requests
    with open_i2c("i2c:1?force=1") as bus, pytest.raises(DeviceNotResponding):
        bus.read_byte(0x22)
    assert smbus2.smbus2.I2C_SLAVE_FORCE in [req for _, req in kernel.ioctl_log]
    with pytest.raises(UnknownBackend, match="boolean"):
        open_i2c("i2c:1?force=maybe")


def test_real_os_still_works_inside_the_fake(kernel, tmp_path):
    path = tmp_path / "x.txt"
    path.write_text("hello")  # the shim only intercepts /dev/i2c-N
    assert path.read_text() == "hello"


# -- EmulatedSMBus ------------------------------------------------------------------
def test_emulated_bus_absent_address_is_eremoteio_like_linux():
    bus = EmulatedSMBus(bus=1)
    assert isinstance(bus, I2cBus)  # the same contract as the real backend
    with pytest.raises(OSError) as info:
        bus.read_byte_data(0x60, 0)
    assert info.value.errno == errno.EREMOTEIO


def test_emulated_bus_word_order_and_block_limits():
    bus = EmulatedSMBus(1)
    dev = bus.attach(0x50, RegisterFile())
    assert bus.read_word_data(0x50, 0x10) == 0x1110  # regs 0x10, 0x11: low byte first
    with pytest.raises(ValueError):
        bus.read_i2c_block_data(0x50, 0, 33)
    with pytest.raises(ValueError):
        bus.write_byte_data(0x50, 0, 256)
    with pytest.raises(ValueError, match="already taken"):
        bus.attach(0x50, RegisterFile())
    r = smbus2.i2c_msg.read(0x50, 3)
    bus.i2c_rdwr(smbus2.i2c_msg.write(0x50, [0xFE]), r)
    assert list(r) == [0xFE, 0xFF, 0x00]  # auto-increment wraps in this device
    assert dev.writes[-1] == b"\xfe"


def test_emulated_bus_observer_sees_failed_message_and_fault_count():
    bus = EmulatedSMBus(1)
    bus.attach(0x50, RegisterFile())
    seen: list[BusMessage] = []
    bus.add_observer(seen.append)
    bus.fail_next(0x50, errno.EIO, count=2)
    for _ in range(2):
        with pytest.raises(OSError) as info:
            bus.read_byte_data(0x50, 1)
        assert info.value.errno == errno.EIO
    assert bus.read_byte_data(0x50, 1) == 1
    assert [m.errno for m in seen] == [errno.EIO, errno.EIO, None, None]
    with pytest.raises(OSError):
        bus.read_byte(0x33)
    assert seen[-1] == BusMessage(1, 0x33, True, b"", errno.EREMOTEIO)


def test_emulated_bus_closed_and_context_manager():
    with EmulatedSMBus(1) as bus:
        bus.attach(0x50, RegisterFile())
        assert bus.read_byte_data(0x50, 5) == 5
    with pytest.raises(OSError) as info:
        bus.read_byte_data(0x50, 5)
    assert info.value.errno == errno.EBADF
    bus.open(1)
    assert bus.read_byte_data(0x50, 5) == 5


def test_general_call_reaches_every_device():
    class Resettable(RegisterFile):
        resets = 0

        def general_call(self, data: bytes) -> None:
            if data == b"\x06":
                self.resets += 1

    bus = EmulatedSMBus(1)
    a, b = bus.attach(0x48, Resettable()), bus.attach(0x49, Resettable())
    bus.write_byte(0x00, 0x06)
    assert (a.resets, b.resets) == (1, 1)
