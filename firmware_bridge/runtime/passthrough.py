"""The P2OS pass-through: the robot's own application talks to the bridge as it would to the robot.

::

    application (ARIA, ROS p2os, ...)  --TCP 127.0.0.1:8101 or a pty-->  PassThrough  --PioneerRobot-->  robot
        SYNC0/1/2, OPEN, CLOSE          answered here (runtime/app_session.py)
        other commands, PULSE included  forwarded to the robot (PioneerRobot.forward)
        SIPs and the packets it asked   relayed back; with fused_pose the SIPs' XPOS/YPOS/THPOS carry the
        for                             fused estimate (robot model units, CONTROL shifted along, checksum new)

One application at a time. On TCP a second one is refused: its connection is
accepted and closed at once, before any byte (it reads end-of-file; an ARIA
program reports that it could not connect instead of retrying SYNC for 11 s).
A pty has no connections: whoever opens the device is the application, and
closing it (the master reads a hang-up) is its disconnect.

While an application's session is open the driver sends no PULSEs of its own
(``robot.keepalive``): the application's keep the robot's watchdog, as without
the bridge. When it sends CLOSE or disconnects, relaying stops and the robot
gets E_STOP and ENABLE 0 at once (:meth:`AppSession.leave_commands`); the
bridge's own session and estimates go on. The application's side is captured
on its own serial interface (``passthrough``; in = from the application, out =
to it); what goes to the robot is on ``pioneer`` as always.

Threads: ``passthrough-accept`` (TCP) or ``passthrough-pty``, and one
``passthrough-app`` per connection. Robot packets are queued to the
application's thread from the robot reader (bounded; a full queue drops the
oldest, counted), so a slow application never blocks the robot link.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import select
import socket
import struct
import threading
import tty
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from firmware_bridge.errors import ConfigError, TransportClosed, TransportError
from firmware_bridge.protocols.p2os_commands import Command
from firmware_bridge.protocols.p2os_framing import Frame, P2osFrameDecoder, encode_frame
from firmware_bridge.runtime.app_session import AppSession, Closed, Forward, Opened, Reply
from firmware_bridge.transport.base import ByteStream
from firmware_bridge.transport.fd_stream import FdStream
from firmware_bridge.transport.tcp import TcpStream

__all__ = ["PassThrough", "PoseSource", "rewrite_sip_pose"]

log = logging.getLogger(__name__)

#: () -> (x_m, y_m, theta_rad) in the bridge's start frame, or None when there is no estimate yet
PoseSource = Callable[[], tuple[float, float, float] | None]
_SIP_TYPES = frozenset(range(0x30, 0x35))
_POSE = struct.Struct("<HHH")  # XPOS, YPOS, THPOS at payload offset 0
_CONTROL = struct.Struct("<H")  # CONTROL at payload offset 13 (after LVEL, RVEL, BATTERY, STALL+BUMPERS)
_CONTROL_AT = 13
_QUEUE_FRAMES = 256
_SEND_TIMEOUT_S = 2.0


def rewrite_sip_pose(frame: Frame, pose: tuple[float, float, float], params: Any) -> bytes:
    """The SIP ``frame`` with XPOS/YPOS/THPOS set to ``pose`` (m, m, rad) in ``params``' units.

    Everything else stays byte for byte, but CONTROL (the heading setpoint, in
    the same units as THPOS) is shifted by the same amount, so that ARIA's
    ``CONTROL - THPOS`` still says what the controller is steering for. The
    checksum is recomputed (:func:`encode_frame`).
    """
    payload = bytearray(frame.payload)
    if len(payload) < _CONTROL_AT + 2:
        raise ValueError(f"SIP of {len(payload)} bytes has no pose fields")
    units = params.heading_units
    x_m, y_m, theta_rad = pose
    xpos = round(x_m * 1000.0 / params.dist_conv_mm) & 0x7FFF
    ypos = round(y_m * 1000.0 / params.dist_conv_mm) & 0x7FFF
    thpos = round(theta_rad / params.angle_conv_rad) % units
    raw_th = struct.unpack_from("<h", payload, 4)[0]
    control = (struct.unpack_from("<h", payload, _CONTROL_AT)[0] + thpos - raw_th) % units
    _POSE.pack_into(payload, 0, xpos, ypos, thpos)
    _CONTROL.pack_into(payload, _CONTROL_AT, control)
    return encode_frame(frame.type_id, bytes(payload))


#: the P2OS decoder counts of the applications' bytes, summed over every application in the status
_DECODER_COUNTS = ("junk_bytes", "bad_checksum", "bad_length")


class _AppLink:
    """One application's connection: its stream (tapped when capturing), session, outgoing queue."""

    def __init__(self, stream: ByteStream, fd: int, peer: str, session: AppSession) -> None:
        self.stream = stream
        self.fd = fd
        self.peer = peer
        self.session = session
        self.decoder = P2osFrameDecoder()
        self._queue: deque[bytes] = deque()
        self._lock = threading.Lock()
        self.wake_r, self.wake_w = os.pipe()
        os.set_blocking(self.wake_r, False)
        os.set_blocking(self.wake_w, False)
        self.dropped = 0

    def post(self, data: bytes) -> None:
        with self._lock:
            if len(self._queue) >= _QUEUE_FRAMES:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(data)
        try:
            os.write(self.wake_w, b"\0")
        except BlockingIOError:
            pass  # a wake-up is already pending

    def take(self) -> list[bytes]:
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def close(self) -> None:
        for fd in (self.wake_r, self.wake_w):
            try:
                os.close(fd)
            except OSError:
                pass


class PassThrough:
    """Serves the P2OS server side to one application on TCP (``listen``) or a pty (``pty``)."""

    def __init__(self, robot: Any, *, listen: tuple[str, int] | None = None, pty: str | None = None,
                 fused_pose: bool = False, pose_source: PoseSource | None = None, capture: Any = None) -> None:
        if (listen is None) == (pty is None):
            raise ValueError("give exactly one of listen=(host, port) and pty=LINK ('' for no symlink)")
        if fused_pose and pose_source is None:
            raise ValueError("fused_pose needs a pose_source")
        self.robot = robot
        self.listen = listen
        self.pty_link = pty
        self.fused_pose = fused_pose
        self.pose_source = pose_source
        self.capture = capture
        self.stats: Counter[str] = Counter()
        self._decoder_done: Counter[str] = Counter()  # the decoder counts of the applications that left
        self.where: str | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []  # the accept / pty thread
        self._app_threads: list[threading.Thread] = []
        self._link: _AppLink | None = None
        self._link_lock = threading.Lock()
        self._listener: socket.socket | None = None
        self._master: int | None = None
        self._origin: tuple[float, float, float] | None = None  # the application's SETO, fused_pose only

    # -- life cycle ------------------------------------------------------------------------
    def start(self) -> str:
        """Bind (TCP) or create the pty, start serving; returns where (``tcp://H:P`` or the pty path).

        ConfigError for an address this machine does not have (exit 2), TransportError
        when it cannot listen there (port in use, no permission: exit 1).
        """
        if self.listen is not None:
            self.where = self._bind(*self.listen)
            target = self._accept_loop
            name = "passthrough-accept"
        else:
            self.where = self._open_pty(self.pty_link or None)
            target = self._pty_loop
            name = "passthrough-pty"
        self.robot.add_frame_listener(self._on_robot_frame)
        t = threading.Thread(target=target, name=name, daemon=True)
        t.start()
        self._threads.append(t)
        log.info("pass-through: serving P2OS on %s (fused pose %s)", self.where, "on" if self.fused_pose else "off")
        return self.where

    def stop(self) -> None:
        """Stop serving; an application still connected is treated as disconnected (the robot is stopped)."""
        self._stop.set()
        for t in self._threads:
            t.join(3.0)
        self._threads.clear()
        for t in self._app_threads:  # the accept thread has ended: no new ones
            t.join(3.0)
        self._app_threads.clear()
        try:
            self.robot.remove_frame_listener(self._on_robot_frame)
        except ValueError:
            pass
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        if self._master is not None:
            try:
                os.close(self._master)
            except OSError:
                pass
            self._master = None
        if self.pty_link and os.path.islink(self.pty_link):
            os.unlink(self.pty_link)

    @property
    def connected(self) -> bool:
        """An application's session is open."""
        link = self._link
        return link is not None and link.session.open

    def status(self) -> dict[str, Any]:
        link = self._link
        return {"where": self.where, "application": link.peer if link is not None else None,
                "session": link.session.state if link is not None else None, **dict(self.stats)}

    # -- TCP ---------------------------------------------------------------------------------
    def _bind(self, host: str, port: int) -> str:
        try:
            infos = socket.getaddrinfo(host, port, socket.AF_UNSPEC, socket.SOCK_STREAM, 0, socket.AI_PASSIVE)
        except socket.gaierror as exc:
            raise ConfigError(f"cannot listen on {host}:{port}: {exc.strerror}", key="passthrough.listen") from None
        family, _, _, _, address = infos[0]
        sock = socket.socket(family, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(address)
            sock.listen(2)
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRNOTAVAIL:
                raise ConfigError(f"cannot listen on {host}:{port}: this machine has no such address",
                                  key="passthrough.listen") from None
            raise TransportError(f"cannot listen for the pass-through: {exc.strerror or exc}",
                                 port=f"tcp://{host}:{port}") from None
        sock.settimeout(0.2)  # to notice stop
        self._listener = sock
        bound = sock.getsockname()
        return f"tcp://{bound[0]}:{bound[1]}"

    def _accept_loop(self) -> None:
        assert self._listener is not None
        while not self._stop.is_set():
            try:
                conn, peer = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                raise
            who = f"tcp://{peer[0]}:{peer[1]}"
            conn.settimeout(_SEND_TIMEOUT_S)  # an application that stops reading cannot block its thread long
            link = self._claim(TcpStream.from_socket(conn, who, timeout=0.0), conn.fileno(), who)
            if link is None:
                self.stats["refused"] += 1
                busy = self._link
                log.warning("pass-through: refused %s: %s is connected (one application at a time)", who,
                            busy.peer if busy is not None else "another application")
                try:
                    conn.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                conn.close()
                continue
            t = threading.Thread(target=self._serve_quietly, args=(link,), name="passthrough-app", daemon=True)
            self._app_threads = [x for x in self._app_threads if x.is_alive()] + [t]
            t.start()

    # -- pty ---------------------------------------------------------------------------------
    def _open_pty(self, link: str | None) -> str:
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        path = os.ttyname(slave)
        os.close(slave)  # nobody holds the slave: the master reads a hang-up while no application has it open
        self._master = master
        if link:
            try:
                if os.path.islink(link):
                    os.unlink(link)
                os.symlink(path, link)
            except OSError as exc:
                os.close(master)
                self._master = None
                raise TransportError(f"cannot create the pty link {link}: {exc.strerror or exc}", port=link) from None
            return link
        return path

    def _pty_loop(self) -> None:
        assert self._master is not None
        poller = select.poll()
        poller.register(self._master, select.POLLIN | select.POLLHUP | select.POLLERR)
        while not self._stop.is_set():
            events = poller.poll(100)
            if not events:
                continue
            if events[0][1] & (select.POLLHUP | select.POLLERR):
                self._stop.wait(0.05)  # nobody has the device open
                continue
            stream = FdStream(os.dup(self._master), self.where or "pty", timeout=0.0)
            link = self._claim(stream, stream.fd, self.where or "pty")
            if link is None:
                stream.close()
                continue
            self._serve_quietly(link)

    # -- one application -------------------------------------------------------------------------
    def _claim(self, raw: ByteStream, fd: int, peer: str) -> _AppLink | None:
        """The application's link, if the one slot is free (else None: refuse it)."""
        with self._link_lock:
            if self._link is not None:
                return None
            stream = self.capture.wrap_stream(raw, "passthrough") if self.capture is not None else raw
            session = AppSession(lambda: self.robot.robot_info if self.robot.state == "connected" else None,
                                 bridge_encoders=lambda: self.robot.encoder_mode > 0,
                                 bridge_gyro=lambda: bool(self.robot.gyro))
            self._link = _AppLink(stream, fd, peer, session)
            return self._link

    def _serve_quietly(self, link: _AppLink) -> None:
        try:
            self._serve(link)
        except Exception:  # one application must not take the pass-through down
            self.stats["app_errors"] += 1
            log.exception("pass-through: %s: session failed", link.peer)
            with self._link_lock:
                self._link = None
            self.robot.keepalive = True

    def _serve(self, link: _AppLink) -> None:
        stream, fd, peer, session = link.stream, link.fd, link.peer, link.session
        self.stats["applications"] += 1
        log.info("pass-through: application %s connected", peer)
        reason = "disconnected"
        poller = select.poll()
        poller.register(fd, select.POLLIN | select.POLLHUP | select.POLLERR)
        poller.register(link.wake_r, select.POLLIN)
        try:
            while not self._stop.is_set():
                events = dict(poller.poll(200))
                if link.wake_r in events:
                    try:
                        os.read(link.wake_r, 4096)
                    except BlockingIOError:
                        pass
                ev = events.get(fd, 0)
                if ev:
                    data = stream.read_available()
                    if not data and ev & (select.POLLHUP | select.POLLERR):
                        break  # hung up (a pty's application closed the device)
                    if data:
                        if self._on_app_bytes(link, data):
                            reason = "CLOSE"
                            break
                for chunk in link.take():
                    stream.write(chunk)
            else:
                reason = "pass-through stopped"
        except TransportClosed:
            pass  # the application went away (EOF, reset, EIO)
        except TransportError as exc:
            log.info("pass-through: %s: %s", peer, exc)
        finally:
            was_open = session.state in ("open", "closed")
            with self._link_lock:
                self._link = None
            self.robot.keepalive = True
            if was_open:
                self._leave(session, peer, reason)
            else:
                log.info("pass-through: %s left before OPEN (%s)", peer, reason)
            self.stats["queue_dropped"] += link.dropped
            for key in _DECODER_COUNTS:  # (set here too: a CLOSE returns from _on_app_bytes before its count)
                self._decoder_done[key] += link.decoder.stats[key]
                self.stats[f"app_decoder_{key}"] = self._decoder_done[key]
            self.stats.update({f"app_{k}": v for k, v in session.stats.items()})
            try:
                stream.close()
            except TransportError:
                pass
            link.close()

    def _on_app_bytes(self, link: _AppLink, data: bytes) -> bool:
        """Feed the application's bytes through its session; True when it sent CLOSE."""
        for frame in link.decoder.feed(data):
            for action in link.session.on_frame(frame):
                if isinstance(action, Reply):
                    link.stream.write(action.data)
                elif isinstance(action, Forward):
                    if action.command == Command.SETO and self.fused_pose:
                        self._origin = self._fused()
                    if not self.robot.forward(action.data):
                        self.stats["forward_dropped"] += 1
                elif isinstance(action, Opened):
                    self.robot.keepalive = False  # the application's PULSEs keep the robot's watchdog now
                    self._origin = None
                    log.info("pass-through: %s opened its session", link.peer)
                elif isinstance(action, Closed):
                    return True
        for key in _DECODER_COUNTS:  # every application's, not the last one's alone
            self.stats[f"app_decoder_{key}"] = self._decoder_done[key] + link.decoder.stats[key]
        return False

    def _leave(self, session: AppSession, peer: str, reason: str) -> None:
        """The application left: stop relaying (done: its link is gone), stop the robot at once."""
        for data in session.leave_commands():
            self.robot.forward(data)
        self.stats["robot_stops"] += 1
        log.info("pass-through: %s left (%s): robot stopped (E_STOP, ENABLE 0)", peer, reason)

    # -- robot -> application ----------------------------------------------------------------------
    def _fused(self) -> tuple[float, float, float] | None:
        return self.pose_source() if self.pose_source is not None else None

    def _on_robot_frame(self, frame: Frame) -> None:
        link = self._link
        if link is None or not link.session.relay(frame):
            return
        data = None
        if self.fused_pose and frame.type_id in _SIP_TYPES and self.robot.params is not None:
            pose = self._fused()
            if pose is not None:
                try:
                    data = rewrite_sip_pose(frame, self._in_app_frame(pose), self.robot.params)
                    self.stats["sips_rewritten"] += 1
                except ValueError:
                    self.stats["sips_short"] += 1
        link.post(data if data is not None else frame.encode())
        self.stats["relayed"] += 1

    def _in_app_frame(self, pose: tuple[float, float, float]) -> tuple[float, float, float]:
        """``pose`` relative to the application's last SETO (its own odometry origin), if it sent one."""
        if self._origin is None:
            return pose
        x0, y0, th0 = self._origin
        dx, dy = pose[0] - x0, pose[1] - y0
        c, s = math.cos(th0), math.sin(th0)
        return c * dx + s * dy, -s * dx + c * dy, pose[2] - th0
