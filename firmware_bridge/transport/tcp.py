"""Plain TCP client byte stream (MobileSim / AMRISim / our emulator on port 8101).

``tcp://HOST:PORT[?timeout=S&connect_timeout_s=S]``. TCP_NODELAY is set: P2OS
packets are small and latency matters more than segment count. A peer that
hangs up makes reads, writes and ``in_waiting`` raise TransportClosed.
"""

from __future__ import annotations

import errno
import fcntl
import math
import select
import socket
import termios
import time
from typing import Any

from firmware_bridge.errors import (
    PortNotFound,
    TransportClosed,
    TransportError,
    TransportTimeout,
    UnknownBackend,
)
from firmware_bridge.transport.base import ByteStream
from firmware_bridge.transport.registry import TransportUrl

__all__ = ["open_tcp", "TcpStream", "VALID_OPTIONS", "split_host_port"]

VALID_OPTIONS = ("timeout", "connect_timeout_s", "nodelay")


def split_host_port(target: str, *, default_port: int | None = None) -> tuple[str, int]:
    """``"127.0.0.1:8101"`` -> ``("127.0.0.1", 8101)``; ValueError if malformed."""
    host, sep, port_text = target.rpartition(":")
    if not sep:
        if default_port is None:
            raise ValueError(f"{target!r} has no port; expected HOST:PORT")
        host, port_text = target, str(default_port)
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError as exc:
        raise ValueError(f"bad port in {target!r}") from exc
    if not 0 <= port <= 65535:
        raise ValueError(f"port {port} out of range in {target!r}")
    return host, port


def local_address_problem(host: str) -> str | None:
    """Why this machine cannot listen on ``host`` at all (a name that does not resolve, an address it does
    not have: the user's mistake, exit 2), or None. Binds an ephemeral port, so a busy port is not asked."""
    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        return f"unknown host {host!r} ({exc.strerror or exc})"
    except UnicodeError:
        return f"unknown host {host!r}"
    for family, kind, proto, _name, address in infos:
        probe = socket.socket(family, kind, proto)
        try:
            probe.bind(address)
            return None
        except OSError as exc:
            if exc.errno != errno.EADDRNOTAVAIL:
                return None  # not this question's business (permissions, ...): the real bind says
        finally:
            probe.close()
    return f"this machine has no address {host!r}"


class TcpStream(ByteStream):
    """A :class:`ByteStream` over a connected TCP socket (client side or an accepted one)."""

    def __init__(self, sock: socket.socket, port: str, *, timeout: float | None = 0.1,
                 nodelay: bool = True) -> None:
        super().__init__(port, timeout=timeout)
        self.sock = sock
        if nodelay:
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                pass

    @classmethod
    def from_socket(cls, sock: socket.socket, port: str | None = None, **kwargs: Any) -> TcpStream:
        """Wrap an accepted socket (server side)."""
        if port is None:
            host, peer_port = sock.getpeername()[:2]
            port = f"tcp://{host}:{peer_port}"
        return cls(sock, port, **kwargs)

    def _closed_error(self, why: str) -> TransportClosed:
        return TransportClosed(why, port=self.port)

    def _read_internal(self, size: int, timeout: float | None) -> bytes:
        deadline = None if timeout is None else time.monotonic() + timeout
        out = bytearray()
        while len(out) < size:
            remaining = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            try:
                ready, _, _ = select.select([self.sock], [], [], remaining)
            except (OSError, ValueError) as exc:
                raise self._closed_error(f"socket error ({exc})") from exc
            if not ready:
                break
            try:
                chunk = self.sock.recv(size - len(out))
            except (ConnectionError, OSError) as exc:
                raise self._closed_error(f"connection reset ({exc})") from exc
            if not chunk:
                if out:
                    break  # deliver what came before the hang-up; the next call raises
                raise self._closed_error("peer closed the connection")
            out += chunk
            if deadline is not None and time.monotonic() >= deadline:
                break
        return bytes(out)

    def _write_internal(self, data: bytes) -> None:
        try:
            self.sock.sendall(data)
        except (ConnectionError, OSError) as exc:
            raise self._closed_error(f"send failed ({exc})") from exc

    def _in_waiting_internal(self) -> int:
        try:
            buf = fcntl.ioctl(self.sock.fileno(), termios.FIONREAD, b"\0\0\0\0")
            n = int.from_bytes(buf, "little")
            if n:
                return n
            ready, _, _ = select.select([self.sock], [], [], 0)
            if ready and not self.sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT):
                raise self._closed_error("peer closed the connection")
            return 0
        except BlockingIOError:
            return 0
        except (ConnectionError, OSError, ValueError) as exc:
            if isinstance(exc, TransportError):
                raise
            raise self._closed_error(f"socket error ({exc})") from exc

    def _close_internal(self) -> None:
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()


def tcp_settings(parsed: TransportUrl, **opts: Any) -> tuple[str, int, float | None, float, bool]:
    """``(host, port, timeout, connect_timeout_s, nodelay)`` of ``tcp://HOST:PORT``, checked without
    connecting (UnknownBackend naming the URL when an option or value is wrong)."""
    options: dict[str, Any] = {**parsed.options, **opts}
    unknown = sorted(set(options) - set(VALID_OPTIONS))
    if unknown:
        raise UnknownBackend(f"unknown tcp option(s) {', '.join(unknown)}; valid: {', '.join(VALID_OPTIONS)}",
                             port=parsed.raw)
    try:
        host, port = split_host_port(parsed.target)
        timeout = None if options.get("timeout") in (None, "none") else float(options.get("timeout", 0.1))
        connect_timeout_s = float(options.get("connect_timeout_s", 5.0))
        nodelay = str(options.get("nodelay", True)).lower() not in ("0", "false", "no", "off")
    except ValueError as exc:
        raise UnknownBackend(f"{parsed.raw!r}: {exc}", port=parsed.raw) from exc
    for name, value in (("timeout", timeout), ("connect_timeout_s", connect_timeout_s)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise UnknownBackend(f"{parsed.raw!r}: {name} must be a number of seconds > 0, got {value!r}",
                                 port=parsed.raw)
    return host, port, timeout, connect_timeout_s, nodelay


def open_tcp(parsed: TransportUrl, **opts: Any) -> TcpStream:
    """Connect to ``tcp://HOST:PORT``."""
    host, port, timeout, connect_timeout_s, nodelay = tcp_settings(parsed, **opts)
    name = f"tcp://{host}:{port}"
    try:
        sock = socket.create_connection((host, port), timeout=connect_timeout_s)
    except TimeoutError as exc:
        raise TransportTimeout(f"connect timed out after {connect_timeout_s} s", port=name) from exc
    except ConnectionRefusedError as exc:
        raise PortNotFound("connection refused (nothing listening)", port=name, errno=exc.errno) from exc
    except socket.gaierror as exc:
        raise PortNotFound(f"unknown host ({exc})", port=name) from exc
    except OSError as exc:
        raise TransportError(f"cannot connect ({exc})", port=name, errno=exc.errno) from exc
    sock.settimeout(None)
    return TcpStream(sock, name, timeout=timeout, nodelay=nodelay)
