"""The P2OS pass-through, against an independent client written here from the P2OS manual.

The client below frames, checksums and parses with its own few lines (devices.md
2.2-2.7, real-clients.md 1), no project code, and talks to ``firmware-bridge
run`` (in this process, real clock, emulated robot) over real TCP on 127.0.0.1,
then over a real pty with pyserial. It SYNCs, OPENs, drives the robot (ENABLE,
VEL, RVEL), reads SIPs; with ``fused_pose`` it finds the bridge's estimate in
them. It leaves without CLOSE: the robot must be stopped within 100 ms while the
bridge's estimates go on. A second client is refused.
"""

from __future__ import annotations

import json
import os
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time

import pytest

from firmware_bridge.capture.reader import read_capture
from firmware_bridge.capture.replay import replay_capture
from firmware_bridge.config import default_config, override_section
from firmware_bridge.runtime.daemon import run_daemon

pytestmark = pytest.mark.module_time(s=16)  # the longest modules start first (tests/conftest.py)

# -- an independent P2OS client --------------------------------------------------------------------------


def checksum(body: bytes) -> int:
    c = 0
    for i in range(0, len(body) - 1, 2):
        c = (c + ((body[i] << 8) | body[i + 1])) & 0xFFFF
    return c ^ body[-1] if len(body) % 2 else c


def command(number: int, arg: int | None = None) -> bytes:
    body = bytes([number]) if arg is None else \
        bytes([number, 0x3B if arg >= 0 else 0x1B]) + abs(arg).to_bytes(2, "little")
    c = checksum(body)
    return b"\xfa\xfb" + bytes([len(body) + 2]) + body + bytes([c >> 8, c & 0xFF])


class P2osClient:
    """A client on anything with ``send(bytes)`` / ``recv(n)``; packets as ``(type, payload, t_monotonic)``."""

    def __init__(self, send, recv) -> None:
        self._send, self._recv = send, recv
        self.buf = bytearray()
        self.bad = 0

    def send(self, number: int, arg: int | None = None) -> None:
        self._send(command(number, arg))

    def packet(self, deadline_s: float = 2.0):
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            i = self.buf.find(b"\xfa\xfb")
            if i > 0:
                del self.buf[:i]
            if i >= 0 and len(self.buf) >= 3 and len(self.buf) >= 3 + self.buf[2]:
                n = self.buf[2]
                body, ck = bytes(self.buf[3:1 + n]), self.buf[1 + n] << 8 | self.buf[2 + n]
                del self.buf[:3 + n]
                if checksum(body) != ck:
                    self.bad += 1
                    continue
                return body[0], body[1:], time.monotonic()
            data = self._recv(4096)
            if data is None:
                continue
            if data == b"":
                raise EOFError("the server closed the connection")
            self.buf += data
        raise TimeoutError("no packet")

    def expect(self, type_id: int, deadline_s: float = 2.0):
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            t, payload, _ = self.packet(end - time.monotonic())
            if t == type_id:
                return payload
        raise TimeoutError(f"no packet of type {type_id}")

    def sync_and_open(self) -> list[str]:
        """SYNC0/1/2 (the SYNC2 reply: name, class, subtype), then OPEN 1 as ARIA sends it."""
        self.send(0)
        self.expect(0)
        self.send(1)
        self.expect(1)
        self.send(2)
        identity = self.expect(2).split(b"\0")[:3]
        self.send(1, 1)
        return [s.decode() for s in identity]


def sip_fields(payload: bytes) -> tuple[int, int, int, int, int]:
    """XPOS (15 bit), YPOS (15 bit), THPOS, left and right wheel speed."""
    x, y, th, lv, rv = struct.unpack_from("<HHhhh", payload)
    return x & 0x7FFF, y & 0x7FFF, th, lv, rv


def socket_io(sock: socket.socket):
    def recv(n):
        try:
            return sock.recv(n)
        except TimeoutError:
            return None
    return sock.sendall, recv


# -- the daemon --------------------------------------------------------------------------------------------


class Daemon:
    def __init__(self, cfg, tmp_path) -> None:
        self.out = tmp_path / "run.jsonl"
        self.capture = tmp_path / "run.pcapng"
        self.stop = threading.Event()
        self.started = threading.Event()
        self.where: list[str] = []
        self.station = None
        self.code = None
        self.thread = threading.Thread(target=self._run, args=(cfg,), name="daemon-under-test")

    def _run(self, cfg) -> None:
        def on_started(station):
            self.station = station
            self.started.set()
        self.code = run_daemon(cfg, out=str(self.out), capture_path=str(self.capture), stop_event=self.stop,
                               install_signals=False, on_started=on_started, on_listening=self.where.append,
                               duration_s=120)

    def __enter__(self):
        self.thread.start()
        assert self.started.wait(30), "the daemon did not start"
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(30)
        assert not self.thread.is_alive()

    def records(self):
        return [json.loads(line) for line in self.out.read_text().splitlines()]

    def wait(self, predicate, deadline_s: float, what: str) -> None:
        end = time.monotonic() + deadline_s
        while not predicate():
            assert time.monotonic() < end, f"timed out waiting for {what}"
            time.sleep(0.005)  # bounded polling on a condition, with a deadline


def base_config(**passthrough):
    cfg = default_config()
    cfg = override_section(cfg, "emulation", {"route": "idle"}, "test")
    cfg = override_section(cfg, "gyro", {"null_calibration_s": 0.3}, "test")
    cfg = override_section(cfg, "sinks", {"status_period_s": 0.0}, "test")
    return override_section(cfg, "passthrough", passthrough, "test")


# -- TCP: drive, fused pose, refusal, disconnect ---------------------------------------------------------------


@pytest.fixture(scope="module")
def tcp_run(tmp_path_factory):
    """One whole session through the pass-through; the tests below check what was seen."""
    tmp = tmp_path_factory.mktemp("passthrough")
    # filter mode "odometry" with a wheelbase 12 % larger than the controller's: the fused heading is
    # 0.357 / 0.40 of the robot's own, so a SIP that carries it cannot be mistaken for a relayed one
    cfg = base_config(listen="127.0.0.1:0", fused_pose=True)
    cfg = override_section(cfg, "filter", {"mode": "odometry"}, "test")
    cfg = override_section(cfg, "robot", {"wheelbase_m": 0.40}, "test")
    seen: dict = {"tmp": tmp, "cfg": cfg}
    with Daemon(cfg, tmp) as d:
        station = d.station
        rig = station.rig
        raw = []  # the robot's own pose, SIP by SIP, as the bridge decodes it
        station.robot.add_listener(lambda st: raw.append((st.t_s, st.theta_rad)) if hasattr(st, "theta_rad")
                                   else None)
        host, port = d.where[0].removeprefix("tcp://").rsplit(":", 1)
        sock = socket.create_connection((host, int(port)), timeout=0.05)
        client = P2osClient(*socket_io(sock))
        seen["identity"] = client.sync_and_open()
        seen["robot_identity"] = [rig.pioneer.name, rig.pioneer.robot_class, rig.pioneer.subclass]
        client.send(4, 1)  # ENABLE 1
        sips = []
        t_end = time.monotonic() + 3.0
        next_cmd = 0.0
        while time.monotonic() < t_end:
            if time.monotonic() >= next_cmd:  # as ARIA: VEL and RVEL repeated every 500 ms
                client.send(11, 150)
                client.send(21, 10)
                next_cmd = time.monotonic() + 0.5
            t, payload, at = client.packet()
            if t in (0x32, 0x33):
                sips.append((at, sip_fields(payload), station.robot.latest_status))
            if len(sips) == 15:  # a second application while the first is connected
                other = socket.create_connection((host, int(port)), timeout=2.0)
                t0 = time.monotonic()
                seen["second"] = other.recv(16)
                seen["second_after_s"] = time.monotonic() - t0
                other.close()
        seen["sips"] = sips
        seen["raw"] = list(raw)
        client.send(7)  # SETO: the application resets its odometry; it sees the fused pose from here on
        seto = []
        while len(seto) < 3:
            t, payload, _ = client.packet()
            if t in (0x32, 0x33):
                seto.append(sip_fields(payload))
        seen["after_seto"] = seto[-1]
        seen["bad_checksums"] = client.bad
        # leave without CLOSE
        t_close = station.clock.now()
        ticks_before = station.scheduler.ticks
        sock.close()

        def stopped():
            return [c for c in rig.pioneer.commands_seen if c[0] >= t_close and c[1] == "E_STOP"]
        d.wait(lambda: bool(stopped()), 2.0, "E_STOP after the disconnect")
        seen["stop_after_s"] = stopped()[0][0] - t_close
        print(f"robot stopped {seen['stop_after_s'] * 1000:.1f} ms after the disconnect")
        d.wait(lambda: rig.world.v_left_m_s == 0.0 and rig.world.v_right_m_s == 0.0, 1.0, "wheels at rest")
        d.wait(lambda: station.scheduler.ticks >= ticks_before + 20, 5.0, "estimates after the disconnect")
        seen["after"] = dict(station.bridge.last_records["odometry"])
        seen["link_after"] = station.robot.state
        seen["commands"] = list(rig.pioneer.commands_seen)
        seen["t_close"] = t_close
        seen["watchdog_stops"] = rig.pioneer.stats["watchdog_stops"]
    seen["code"] = d.code
    seen["records"] = d.records()
    seen["capture"] = d.capture
    return seen


def test_the_client_syncs_with_the_robots_own_identity(tcp_run):
    assert tcp_run["identity"] == tcp_run["robot_identity"] == ["FakeP2", "Pioneer", "p2dx"]
    assert tcp_run["code"] == 0 and tcp_run["bad_checksums"] == 0


def test_the_client_drives_the_robot_and_gets_sips_at_10_hz(tcp_run):
    sips = tcp_run["sips"]
    gaps = [b[0] - a[0] for a, b in zip(sips, sips[1:])]
    assert 25 <= len(sips) <= 35  # 3 s
    assert statistics.median(gaps) == pytest.approx(0.1, abs=0.02)
    after_ramp = [f for _, f, _ in sips[15:]]
    assert all(lv > 100 and rv > 100 for *_, lv, rv in after_ramp)  # VEL 150 with RVEL 10 deg/s
    names = [c[1] for c in tcp_run["commands"]]
    assert "VEL" in names and "RVEL" in names
    assert [c[2] for c in tcp_run["commands"] if c[1] == "VEL"][-1] == 150


def test_with_fused_pose_the_sips_carry_the_bridges_estimate(tcp_run):
    mm, unit = 0.84, 2 * 3.141592653589793 / 4096  # p2dx units
    fused: dict = {}
    for r in tcp_run["records"]:  # the first record of each pose (the later, held ones repeat it)
        fused.setdefault((round(r["x_m"] * 1000 / mm) & 0x7FFF, round(r["y_m"] * 1000 / mm) & 0x7FFF,
                          round(r["theta_rad"] / unit) % 4096), r)
    sips = tcp_run["sips"][5:]
    assert all(f[:3] in fused for _, f, _ in sips)  # every one is a record of the bridge, exactly
    # and not the robot's own pose: between two SIPs the fused heading turned by 0.357/0.40 of what the
    # controller says over the same controller cycles. A record is paired with the controller's SIP of
    # its own cycle: the one that arrived nearest to it (SIPs come every 100 ms, a record's time is its
    # packets' arrival). Increments, not headings: the controller turned before the filter started.
    def controller_theta(record):
        t, theta = min(tcp_run["raw"], key=lambda raw: abs(raw[0] - record["t"]))
        assert abs(t - record["t"]) < 0.03, "no controller SIP in the record's cycle"
        return theta
    first, last = fused[sips[0][1][:3]], fused[sips[-1][1][:3]]
    turned_fused = last["theta_rad"] - first["theta_rad"]
    turned_controller = controller_theta(last) - controller_theta(first)
    assert turned_controller > 0.25  # 4096 units a turn: one unit is under 0.6 % of this
    assert turned_fused / turned_controller == pytest.approx(0.357 / 0.40, abs=0.01)


def test_after_the_applications_seto_its_fused_pose_starts_from_zero(tcp_run):
    x, y, th, lv, rv = tcp_run["after_seto"]
    signed = [v - 0x8000 if v >= 0x4000 else v for v in (x, y)]
    assert lv > 100 and rv > 100  # still driving at 150 mm/s: 0.3 s after SETO is about 45 mm
    assert 0 <= signed[0] * 0.84 < 100 and abs(signed[1]) * 0.84 < 20
    assert min(th % 4096, 4096 - th % 4096) * 2 * 3.141592653589793 / 4096 < 0.1


def test_a_second_application_is_refused(tcp_run):
    assert tcp_run["second"] == b""  # accepted and closed at once: end of file, no byte
    assert tcp_run["second_after_s"] < 1.0


def test_leaving_without_close_stops_the_robot_within_100_ms_and_estimates_go_on(tcp_run):
    assert tcp_run["stop_after_s"] < 0.1
    after = [c[1] for c in tcp_run["commands"] if c[0] >= tcp_run["t_close"]]
    assert after[:2] == ["E_STOP", "ENABLE"] and "CLOSE" not in after[:3]
    assert tcp_run["link_after"] == "connected" and tcp_run["after"]["valid"]
    assert "PULSE" in after  # the bridge keeps the link alive again
    assert tcp_run["watchdog_stops"] == 0


def test_the_application_side_is_captured_and_the_capture_replays(tcp_run):
    recs = [r for r in read_capture(tcp_run["capture"]) if r.interface == "passthrough"]
    inbound = b"".join(r.data for r in recs if r.direction == "in")
    outbound = b"".join(r.data for r in recs if r.direction == "out")
    assert inbound.startswith(command(0)) and command(11, 150) in inbound and command(4, 1) in inbound
    assert b"FakeP2\0Pioneer\0p2dx\0" in outbound
    live = [(r["tick"], r["x_m"], r["y_m"], r["theta_rad"]) for r in tcp_run["records"]]
    replayed = []
    replay_capture(tcp_run["capture"], tcp_run["cfg"], on_record=lambda r: replayed.append(
        (r["tick"], r["x_m"], r["y_m"], r["theta_rad"])))
    assert replayed == live  # the application's bytes are not mistaken for the robot's


# -- the pty form, with pyserial ---------------------------------------------------------------------------------


def test_the_pty_form_with_pyserial(tmp_path):
    serial = pytest.importorskip("serial")
    link = tmp_path / "ttyP2OS"
    cfg = base_config(pty=str(link))
    with Daemon(cfg, tmp_path) as d:
        assert d.where == [str(link)] and os.path.islink(link)
        rig = d.station.rig
        for _session in range(2):  # a program that closes the port and opens it again starts afresh
            port = serial.Serial(str(link), 9600, timeout=0.05)
            port.write(b"WMS2\r")  # what ARIA writes to a serial port before SYNC0
            client = P2osClient(port.write, lambda n, p=port: p.read(max(p.in_waiting, 1)) or None)
            assert client.sync_and_open() == ["FakeP2", "Pioneer", "p2dx"]
            client.send(4, 1)
            client.send(11, 100)
            sips = [client.packet() for _ in range(8)]
            assert sum(1 for t, *_ in sips if t in (0x32, 0x33)) >= 6
            t_close = d.station.clock.now()
            client.send(2)  # CLOSE
            d.wait(lambda t=t_close: any(c[0] >= t and c[1] == "E_STOP" for c in rig.pioneer.commands_seen),
                   2.0, "E_STOP after CLOSE")
            port.close()
        assert d.station.robot.state == "connected"
    assert d.code == 0 and not os.path.islink(link)


# -- start-up errors: one line, the right code -------------------------------------------------------------------


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "firmware_bridge", "-q", "run", "--duration", "20", *args],
                          capture_output=True, text=True, timeout=120)


def test_a_busy_port_is_one_line_and_exit_1():
    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen(1)
    try:
        port = holder.getsockname()[1]
        proc = _run_cli("--passthrough", f"127.0.0.1:{port}")
    finally:
        holder.close()
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"127.0.0.1:{port}" in lines[0] and "in use" in lines[0], proc.stderr


@pytest.mark.parametrize("address", ["192.0.2.1:8101", "127.0.0.1:70000", "8101"])
def test_a_bad_address_is_one_line_and_exit_2(address):
    proc = _run_cli("--passthrough", address)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "passthrough" in lines[0], proc.stderr
