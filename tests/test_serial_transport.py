"""Real OS transports: pyserial on a pseudo-terminal, loop://, TCP (tcp:// and socket://), with the emulator."""

from __future__ import annotations

import os
import queue
import socket
import threading
import tty

import pytest

from emulators.serve import pioneer_factory, serve_pty, serve_tcp
from firmware_bridge.devices.pioneer import PioneerRobot
from firmware_bridge.devices.samples import EncoderSample, RobotStatus
from firmware_bridge.errors import PortNotFound, TransportClosed, UnknownBackend
from firmware_bridge.runtime.clock import RealClock
from firmware_bridge.transport import open_stream

TIMEOUT_S = 10.0


@pytest.fixture
def real_clock():
    clock = RealClock()
    yield clock
    clock.close()


class Server:
    """Run serve_tcp / serve_pty on a thread; ``address`` is what on_ready gave."""

    def __init__(self, target, *args):
        self.stop = threading.Event()
        ready: queue.Queue = queue.Queue()
        self.thread = threading.Thread(target=target, args=(*args, self.stop, ready.put), name="test-server")
        self.thread.start()
        self.address = ready.get(timeout=TIMEOUT_S)

    def close(self):
        self.stop.set()
        self.thread.join(timeout=TIMEOUT_S)
        assert not self.thread.is_alive()


def drive_session(url: str, clock: RealClock) -> tuple[list, PioneerRobot]:
    """Connect over ``url``, drive, collect 5 SIPs and some encoder samples, close."""
    stream = open_stream(url)
    robot = PioneerRobot(stream, clock, encoder_mode=2, sync_timeout_s=1.0)
    samples: list = []
    enough = threading.Event()

    def listen(sample):
        samples.append(sample)
        if sum(isinstance(s, RobotStatus) for s in samples) >= 5:
            enough.set()

    robot.add_listener(listen)
    robot.connect(timeout_s=TIMEOUT_S)
    pump = clock.call_every(0.02, robot.service)
    try:
        robot.vel(200)
        assert enough.wait(TIMEOUT_S), f"only {len(samples)} samples over {url}"
    finally:
        pump.cancel()
        robot.close(close_stream=True)
    return samples, robot


def test_loop_url_echoes_bytes():
    stream = open_stream("loop://")
    try:
        stream.write(b"\xfa\xfb\x03\x00\x00\x00")
        assert stream.read(6) == b"\xfa\xfb\x03\x00\x00\x00"
        stream.write(b"abc")
        assert stream.read_available() == b"abc"
        assert stream.read_available() == b""
    finally:
        stream.close()


def test_unknown_option_lists_valid_ones():
    with pytest.raises(UnknownBackend, match="baud"):
        open_stream("loop://", speed=9600)
    with pytest.raises(UnknownBackend, match="connect_timeout_s"):
        open_stream("tcp://127.0.0.1:1?colour=red")


def test_missing_device_is_port_not_found(tmp_path):
    missing = str(tmp_path / "ttyNOPE")
    with pytest.raises(PortNotFound, match="ttyNOPE"):
        open_stream(missing)
    with pytest.raises(PortNotFound):
        open_stream(f"serial://{missing}?baud=9600")


def test_pty_hangup_is_transport_closed():
    master, slave = os.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)
    os.close(slave)
    stream = open_stream(f"serial://{path}?baud=9600&timeout=1.0")
    try:
        os.write(master, b"\xfa\xfb")
        assert stream.read(2) == b"\xfa\xfb"
        stream.write(b"hi")
        assert os.read(master, 2) == b"hi"
        os.close(master)  # unplug
        with pytest.raises(TransportClosed, match=path):
            stream.read(1)
    finally:
        stream.close()


def test_driver_over_a_real_pty_through_pyserial(real_clock):
    server = Server(serve_pty, None, pioneer_factory())
    try:
        path = server.address
        assert path.startswith("/dev/")
        for _ in range(2):  # the same pty, two client sessions
            samples, robot = drive_session(path, real_clock)
            assert robot.stats["connects"] == 1
            statuses = [s for s in samples if isinstance(s, RobotStatus)]
            assert statuses[-1].moving and statuses[-1].motors_on
            assert any(isinstance(s, EncoderSample) for s in samples)
    finally:
        server.close()


def test_pty_symlink_is_created_and_removed(tmp_path, real_clock):
    link = str(tmp_path / "ttyP2")
    server = Server(serve_pty, link, pioneer_factory())
    try:
        assert server.address == link and os.path.islink(link)
        samples, _ = drive_session(link, real_clock)
        assert len([s for s in samples if isinstance(s, RobotStatus)]) >= 5
    finally:
        server.close()
    assert not os.path.lexists(link)


@pytest.mark.parametrize("scheme", ["tcp", "socket"])
def test_driver_over_tcp_repeated_sessions(scheme, real_clock):
    server = Server(serve_tcp, "127.0.0.1", 0, pioneer_factory())
    try:
        host, port = server.address
        assert host == "127.0.0.1" and port > 0
        for _ in range(2):
            samples, robot = drive_session(f"{scheme}://127.0.0.1:{port}", real_clock)
            assert robot.stats["connects"] == 1 and robot.config is not None
            assert any(isinstance(s, EncoderSample) for s in samples)
    finally:
        server.close()


def test_tcp_refused_and_server_hangup(real_clock):
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    free_port = probe.getsockname()[1]
    probe.close()
    with pytest.raises(PortNotFound, match=str(free_port)):
        open_stream(f"tcp://127.0.0.1:{free_port}")
    server = Server(serve_tcp, "127.0.0.1", 0, pioneer_factory())
    stream = open_stream(f"tcp://127.0.0.1:{server.address[1]}?timeout=2.0")
    try:
        stream.write(bytes.fromhex("fa fb 03 00 00 00"))
        assert stream.read(6) == bytes.fromhex("fa fb 03 00 00 00")
        server.close()  # the server goes away
        with pytest.raises(TransportClosed):
            for _ in range(100):
                stream.read(1)
    finally:
        stream.close()


def test_tcp_server_survives_garbage_and_a_flood(real_clock):
    server = Server(serve_tcp, "127.0.0.1", 0, pioneer_factory())
    try:
        port = server.address[1]
        with socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT_S) as flood:
            flood.sendall(os.urandom(200_000) + b"\xfa\xfb\xc8" * 1000)
        samples, robot = drive_session(f"tcp://127.0.0.1:{port}", real_clock)
        assert robot.state == "disconnected" and len(samples) >= 5
    finally:
        server.close()
