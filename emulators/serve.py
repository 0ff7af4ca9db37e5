"""Serve an emulator so that unmodified clients can connect: TCP (as MobileSim, port 8101) or a pty.

::

    serve_tcp("127.0.0.1", 8101, make_emulator, stop_event, on_ready)   # one session per connection
    serve_pty("./ttyP2", make_emulator, stop_event, on_ready)             # one emulator on a pty

``make_emulator(clock, stream)`` builds the emulator for one session (see
:func:`pioneer_factory`); the server turns off the emulator's own polling and
feeds it from a reader thread per connection (``emulator.receive(bytes)``),
while a shared :class:`~firmware_bridge.runtime.clock.RealClock` runs its SIP
and control timers. Reads are bounded chunks and the frame decoder is bounded,
so garbage or a flooding client cannot grow memory; a client that stops reading
is dropped after ``send_timeout_s``. Both functions block until ``stop_event``
is set, then stop every thread they started.

The pty: ``os.openpty()``, ``tty.setraw`` on the master (and slave), the slave
path (or a symlink at LINK) is given to ``on_ready``. The server keeps the slave
open, so a client closing and reopening the port is not a hang-up (as on a real
serial line); a client that left without CLOSE finds SIPs still flowing and
recovers the standard way (a SIP during SYNC -> CLOSE -> SYNC again).
"""

from __future__ import annotations

import errno
import logging
import os
import socket
import threading
import tty
from collections.abc import Callable
from typing import Protocol

from emulators.body import DiffDriveBody
from emulators.pioneer import PioneerEmulator
from firmware_bridge.errors import TransportError, UsageError
from firmware_bridge.runtime.clock import Clock, RealClock
from firmware_bridge.transport.base import ByteStream
from firmware_bridge.transport.fd_stream import FdStream
from firmware_bridge.transport.tcp import TcpStream

__all__ = ["serve_tcp", "serve_pty", "pioneer_factory", "FdStream", "DEFAULT_TCP_PORT"]

log = logging.getLogger(__name__)

DEFAULT_TCP_PORT = 8101
READ_CHUNK_BYTES = 4096


class Emulator(Protocol):
    poll_stream: bool

    def receive(self, data: bytes) -> None: ...

    def client_dropped(self) -> None: ...

    def close(self) -> None: ...


MakeEmulator = Callable[[Clock, ByteStream], Emulator]


def pioneer_factory(body: DiffDriveBody | None = None, **emulator_kwargs: object) -> MakeEmulator:
    """A ``make_emulator`` for :class:`PioneerEmulator`; ``body`` shared by all sessions, else one each."""

    def make(clock: Clock, stream: ByteStream) -> PioneerEmulator:
        session_body = body if body is not None else DiffDriveBody(t0_s=clock.now())
        return PioneerEmulator(clock, stream, session_body, **emulator_kwargs)  # type: ignore[arg-type]

    return make


def _pump(stream: ByteStream, emulator: Emulator, stop_event: threading.Event) -> None:
    """Reader loop of one session: bounded chunks into ``emulator.receive``."""
    try:
        while not stop_event.is_set():
            data = stream.read(1)  # waits up to stream.timeout for the first byte
            if data:
                data += stream.read_available(READ_CHUNK_BYTES)
                emulator.receive(data)
    except TransportError as exc:
        log.info("%s: session ended: %s", stream.port, exc)
    except Exception:  # a session must never take the server down
        log.exception("%s: session crashed", stream.port)
    finally:
        emulator.client_dropped()
        emulator.close()
        stream.close()


def serve_tcp(host: str, port: int, make_emulator: MakeEmulator, stop_event: threading.Event,
              on_ready: Callable[[tuple[str, int]], None] | None = None, *, clock: Clock | None = None,
              max_sessions: int = 8, send_timeout_s: float = 2.0) -> None:
    """Accept TCP clients on ``host:port`` (0 = ephemeral) until ``stop_event``; one session each."""
    own_clock = clock is None
    clock = clock if clock is not None else RealClock()
    sessions: list[threading.Thread] = []
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind((host, port))
            listener.listen(4)
        except (OSError, OverflowError) as exc:
            raise _listen_error(host, port, exc) from None
        listener.settimeout(0.1)  # to notice stop_event
        address = listener.getsockname()[:2]
        log.info("serving on tcp://%s:%d", *address)
        if on_ready is not None:
            on_ready((address[0], address[1]))
        count = 0
        while not stop_event.is_set():
            try:
                conn, peer = listener.accept()
            except TimeoutError:
                sessions = [t for t in sessions if t.is_alive()]
                continue
            sessions = [t for t in sessions if t.is_alive()]
            if len(sessions) >= max_sessions:
                log.warning("refusing %s: %d sessions already", peer, len(sessions))
                conn.close()
                continue
            conn.settimeout(send_timeout_s)  # a client that stops reading cannot block the server
            stream = TcpStream.from_socket(conn, f"tcp://{peer[0]}:{peer[1]}")
            try:
                emulator = make_emulator(clock, stream)
            except Exception:
                log.exception("cannot build an emulator for %s", peer)
                stream.close()
                continue
            emulator.poll_stream = False
            count += 1
            thread = threading.Thread(target=_pump, args=(stream, emulator, stop_event),
                                      name=f"p2os-session-{count}", daemon=True)
            sessions.append(thread)
            thread.start()
    finally:
        stop_event.set()
        listener.close()
        for thread in sessions:
            thread.join(timeout=5.0)
        if own_clock:
            clock.close()


def _listen_error(host: str, port: int, exc: BaseException) -> TransportError | UsageError:
    """A TransportError naming the address and why it cannot be listened on (a busy port, ...); a
    UsageError (exit 2) when the address itself is the mistake (none such here, an unknown host)."""
    code = getattr(exc, "errno", None)
    if code == errno.EADDRNOTAVAIL or isinstance(exc, socket.gaierror):
        what = "no such address on this machine" if code == errno.EADDRNOTAVAIL else \
            f"unknown host ({getattr(exc, 'strerror', None) or exc})"
        return UsageError(f"tcp://{host}:{port}: cannot listen: {what}")
    if code == errno.EADDRINUSE:
        reason = "the port is in use (another emulator, or MobileSim, which also uses 8101?); pick another port"
    elif code in (errno.EACCES, errno.EPERM):
        reason = "permission denied (ports below 1024 need privileges)"
    else:
        reason = getattr(exc, "strerror", None) or str(exc)
    return TransportError(f"cannot listen: {reason}", port=f"tcp://{host}:{port}", errno=code)


def serve_pty(link_path: str | None, make_emulator: MakeEmulator, stop_event: threading.Event,
              on_ready: Callable[[str], None] | None = None, *, clock: Clock | None = None) -> None:
    """Serve one emulator on a new pseudo-terminal until ``stop_event``; ``on_ready(path)``."""
    own_clock = clock is None
    clock = clock if clock is not None else RealClock()
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    slave_path = os.ttyname(slave)
    try:
        if link_path:
            if os.path.islink(link_path):
                os.unlink(link_path)
            os.symlink(slave_path, link_path)
        stream = FdStream(master, link_path or slave_path)
        emulator = make_emulator(clock, stream)
        emulator.poll_stream = False
        log.info("serving on %s", link_path or slave_path)
        if on_ready is not None:
            on_ready(link_path or slave_path)
        _pump(stream, emulator, stop_event)  # closes the master
    finally:
        os.close(slave)
        if link_path and os.path.islink(link_path):
            os.unlink(link_path)
        if own_clock:
            clock.close()
