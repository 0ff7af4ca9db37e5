"""`firmware-bridge emulate pioneer --tcp ...` as a process: a protocol-only client connects twice."""

from __future__ import annotations

import signal
import struct
import subprocess
import sys

from test_emulate_tcp_client import CLOSE_1, ENABLE_0, ENABLE_1, ENCODER_2, PULSE, VEL_200, RawClient


def test_cli_emulator_serves_repeated_sessions_to_a_raw_client_and_stops_on_sigterm():
    proc = subprocess.Popen([sys.executable, "-m", "firmware_bridge", "-q", "emulate", "pioneer", "--tcp",
                             "127.0.0.1:0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline().strip()  # the server prints its address when listening
        assert line.startswith("tcp://127.0.0.1:"), line
        port = int(line.rsplit(":", 1)[1])
        for _session in range(2):
            c = RawClient(port)
            name, cls, sub = c.handshake()[:3]
            assert (cls, sub) == (b"Pioneer", b"p2dx")
            c.send(ENABLE_1 + VEL_200 + ENCODER_2)
            sips = encoders = 0
            while sips < 5 or encoders < 3:
                t, data = c.packet()
                if t in (0x32, 0x33):
                    sips += 1
                    c.send(PULSE)
                elif t == 0x90:
                    left, right = struct.unpack("<ii", data)
                    encoders += 1
            c.send(ENABLE_0 + CLOSE_1)
            while c.packet(timeout_s=0.5) is not None:
                pass
            c.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
