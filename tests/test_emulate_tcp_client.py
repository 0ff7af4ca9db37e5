"""A client written from the protocol notes only (raw socket, literal bytes) against the served emulator.

Nothing from firmware_bridge is used on the client side: framing and checksum are
re-implemented here from devices.md 2.2/2.3 and every command is a literal from
the manual table or the real-clients.md dumps.
"""

from __future__ import annotations

import queue
import socket
import struct
import threading
import time

from emulators.serve import pioneer_factory, serve_tcp

SYNC0 = bytes.fromhex("fa fb 03 00 00 00")
SYNC1 = bytes.fromhex("fa fb 03 01 00 01")
SYNC2 = bytes.fromhex("fa fb 03 02 00 02")
OPEN_1 = bytes.fromhex("fa fb 06 01 3b 01 00 02 3b")
PULSE = SYNC0
ENABLE_1 = bytes.fromhex("fa fb 06 04 3b 01 00 05 3b")
ENABLE_0 = bytes.fromhex("fa fb 06 04 3b 00 00 04 3b")
VEL_200 = bytes.fromhex("fa fb 06 0b 3b c8 00 d3 3b")
ENCODER_2 = bytes.fromhex("fa fb 06 13 3b 02 00 15 3b")
CLOSE_1 = bytes.fromhex("fa fb 06 02 3b 01 00 03 3b")


class RawClient:
    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.buf = b""

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def _fill(self, deadline: float) -> bool:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        self.sock.settimeout(remaining)
        try:
            chunk = self.sock.recv(4096)
        except TimeoutError:
            return False
        assert chunk, "server hung up"
        self.buf += chunk
        return True

    def packet(self, timeout_s: float = 5.0) -> tuple[int, bytes] | None:
        """Next (type, data) with a verified checksum, or None on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            start = self.buf.find(b"\xfa\xfb")
            if start >= 0 and len(self.buf) >= start + 3:
                n = self.buf[start + 2]
                if len(self.buf) >= start + 3 + n:
                    body = self.buf[start + 3:start + 3 + n - 2]
                    ck = self.buf[start + 3 + n - 2] << 8 | self.buf[start + 3 + n - 1]
                    self.buf = self.buf[start + 3 + n:]
                    c = 0
                    for i in range(0, len(body) - 1, 2):
                        c = (c + (body[i] << 8 | body[i + 1])) & 0xFFFF
                    if len(body) % 2:
                        c ^= body[-1]
                    assert c == ck, f"bad checksum on {body.hex()}"
                    return body[0], body[1:]
            if not self._fill(deadline):
                return None

    def expect(self, type_id: int, timeout_s: float = 5.0) -> bytes:
        got = self.packet(timeout_s)
        assert got is not None, f"no reply, expected type {type_id:#x}"
        assert got[0] == type_id, f"expected type {type_id:#x}, got {got[0]:#x}"
        return got[1]

    def handshake(self) -> list[bytes]:
        self.send(SYNC0)
        assert self.expect(0) == b""
        self.send(SYNC1)
        assert self.expect(1) == b""
        self.send(SYNC2)
        strings = self.expect(2).split(b"\x00")
        self.send(OPEN_1)
        return strings

    def close(self) -> None:
        self.sock.close()


def test_protocol_only_client_full_session_twice():
    stop = threading.Event()
    ready: queue.Queue = queue.Queue()
    server = threading.Thread(target=serve_tcp, args=("127.0.0.1", 0, pioneer_factory(), stop, ready.put),
                              name="p2os-server")
    server.start()
    try:
        port = ready.get(timeout=5.0)[1]
        for session in range(2):
            c = RawClient(port)
            assert c.handshake()[:3] == [b"FakeP2", b"Pioneer", b"p2dx"], f"session {session}"
            c.send(ENABLE_1 + VEL_200)
            xs = []
            while len(xs) < 8:
                t, data = c.packet()
                if t in (0x32, 0x33):
                    xs.append(struct.unpack_from("<H", data, 0)[0] & 0x7FFF)
                    c.send(PULSE)
            assert xs[-1] > xs[0], "XPOS should grow while driving at 200 mm/s"
            c.send(ENCODER_2)
            lefts, previous = [], None
            while len(lefts) < 5:
                t, data = c.packet()
                if t == 0x90:
                    assert previous in (0x32, 0x33), "ENCODERpac comes right after a SIP"
                    left, right = struct.unpack("<ii", data)
                    lefts.append(left)
                    assert abs(left - right) < 200
                previous = t
            assert lefts == sorted(lefts) and lefts[-1] > lefts[0] > 0
            c.send(ENABLE_0 + CLOSE_1)
            # after CLOSE the stream stops: drain what was in flight, then silence
            while c.packet(timeout_s=0.5) is not None:
                pass
            assert c.packet(timeout_s=0.5) is None
            c.close()
    finally:
        stop.set()
        server.join(timeout=10.0)
    assert not server.is_alive()
