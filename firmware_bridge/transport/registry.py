"""Backends are found by name, imported lazily (python-can's BACKENDS + entry points).

Transport URLs, one per device::

    serial:///dev/ttyS0?baud=9600        a real serial port through pyserial
    /dev/ttyUSB0                         the same, bare path
    socket://127.0.0.1:8101              pyserial URL handlers, passed through as is
    rfc2217://127.0.0.1:2217
    loop://
    tcp://127.0.0.1:8101                 plain TCP client (MobileSim / AMRISim / our emulator)
    i2c:1  or  i2c:/dev/i2c-1            a Linux I2C adapter through smbus2
    can:socketcan:can0                   any python-can interface and channel
    can:virtual:gyro                     python-can's in-process virtual bus
    emu:pioneer  emu:i2c  emu:can        in-process emulators (package ``emulators``)

The ``emu`` scheme (and any third-party scheme) is resolved through the entry
point group ``firmware_bridge.backends``; each entry point names a module that
provides ``open_stream``, ``open_i2c`` and/or ``open_can``. This package never
imports ``emulators`` by name, and uses only what :class:`EmulatorBackend` declares
of it (simulation included).

A station is built on a :class:`TransportOpeners`: :class:`UrlOpeners` for live
runs and simulation, or the replay openers of :mod:`firmware_bridge.capture.replay`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from importlib import metadata
from types import ModuleType
from typing import Any, Protocol, cast
from urllib.parse import parse_qsl, urlsplit

from firmware_bridge.errors import UnknownBackend

__all__ = ["TransportUrl", "parse_url", "parse_bool_option", "BYTE_STREAM_BACKENDS", "load_plugin", "plugin_names",
           "TransportOpeners", "UrlOpeners", "EmulatorBackend", "SimulatedRig", "load_emulator_backend"]

ENTRY_POINT_GROUP = "firmware_bridge.backends"

#: scheme -> (module, factory). Imported only when the scheme is used.
BYTE_STREAM_BACKENDS: dict[str, tuple[str, str]] = {
    "serial": ("firmware_bridge.transport.serial_port", "open_serial"),
    "socket": ("firmware_bridge.transport.serial_port", "open_serial"),
    "rfc2217": ("firmware_bridge.transport.serial_port", "open_serial"),
    "loop": ("firmware_bridge.transport.serial_port", "open_serial"),
    "spy": ("firmware_bridge.transport.serial_port", "open_serial"),
    "tcp": ("firmware_bridge.transport.tcp", "open_tcp"),
}


@dataclass(frozen=True)
class TransportUrl:
    """A parsed transport URL: ``scheme``, the ``target`` after it, and ``options``."""

    raw: str
    scheme: str
    target: str
    options: dict[str, str] = field(default_factory=dict)


def parse_url(url: str) -> TransportUrl:
    """Split ``url`` into scheme, target and query options.

    >>> parse_url("serial:///dev/ttyS0?baud=9600")
    TransportUrl(raw='serial:///dev/ttyS0?baud=9600', scheme='serial', target='/dev/ttyS0', options={'baud': '9600'})
    >>> parse_url("/dev/ttyUSB0").scheme
    'serial'
    >>> parse_url("emu:pioneer").target
    'pioneer'
    """
    if not isinstance(url, str) or not url.strip():
        raise UnknownBackend(f"empty transport URL {url!r}")
    url = url.strip()
    if url.startswith("/"):
        path, _, query = url.partition("?")
        return TransportUrl(url, "serial", path, dict(parse_qsl(query)))
    if ":" not in url:
        raise UnknownBackend(f"transport URL {url!r} has no scheme; expected e.g. serial:///dev/ttyS0, "
                             "tcp://127.0.0.1:8101, i2c:1, can:socketcan:can0, emu:pioneer")
    scheme, _, rest = url.partition(":")
    scheme = scheme.lower()
    if rest.startswith("//"):
        try:
            parts = urlsplit(url)
        except ValueError as exc:  # an unclosed "[" of an IPv6 host, ...
            raise UnknownBackend(f"transport URL {url!r} is malformed: {exc}", port=url) from None
        target = (parts.netloc + parts.path) if parts.netloc else parts.path
        return TransportUrl(url, scheme, target, dict(parse_qsl(parts.query)))
    target, _, query = rest.partition("?")
    return TransportUrl(url, scheme, target, dict(parse_qsl(query)))


def parse_bool_option(name: str, value: Any) -> bool:
    """A URL or keyword option that is a boolean: ``1/0``, ``true/false``, ``yes/no``, ``on/off``."""
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise UnknownBackend(f"option {name}={value!r} is not a boolean (use 1/0, true/false)")


def plugin_names() -> list[str]:
    return sorted({ep.name for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)})


def load_plugin(scheme: str) -> ModuleType:
    """Import the module registered for ``scheme`` in the ``firmware_bridge.backends`` group."""
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == scheme:
            module = ep.load()
            if not isinstance(module, ModuleType):
                module = importlib.import_module(ep.value)
            return module
    raise UnknownBackend(
        f"unknown transport scheme {scheme!r}; built in: {', '.join(sorted(BYTE_STREAM_BACKENDS))}, "
        f"i2c, can; plugins: {', '.join(plugin_names()) or 'none installed'}"
    )


# -- contracts -----------------------------------------------------------------------------------
class TransportOpeners(Protocol):
    """How a station gets its buses: live (URLs, real or ``emu:``) or replayed from a capture.

    ``build_station`` takes one of these; every driver above it is the same object whatever
    opened its transport.
    """

    def open_stream(self, url: str) -> Any:
        """A byte stream shaped like pyserial's ``Serial`` (:class:`~firmware_bridge.transport.base.ByteStream`)."""

    def open_i2c(self, url: str) -> Any:
        """An I2C bus shaped like smbus2's ``SMBus`` (``read_i2c_block_data``, ``i2c_rdwr``, ...)."""

    def open_can(self, url: str) -> Any:
        """A python-can ``BusABC``."""


class SimulatedRig(Protocol):
    """What simulation needs of an emulated rig (the emulator plugin's ``build_rig`` returns one)."""

    def truth_now(self) -> Any:
        """The true state now: t_s, x_m, y_m, theta_rad, speed_m_s, yaw_rate_rad_s."""

    def truth_array(self) -> Any:
        """Ground truth so far, one row per world step: (t_s, x_m, y_m, theta_rad, ...)."""

    def true_calibration(self) -> dict[str, float]:
        """The world's systematic errors in the filter's parameter names (eps_r, eps_l, b_m, eps_g, bias_g_rad_s)."""

    @property
    def bumps_applied(self) -> int:
        """Bumps (non-systematic errors) the world applied so far."""

    def close(self) -> None: ...


class EmulatorBackend(Protocol):
    """The ``firmware_bridge.backends`` plugin contract: the ``open_*`` functions for its URLs, and,
    for ``simulate``, ``build_rig`` with its ``RigOptions``. ``firmware_bridge`` uses nothing else of it."""

    RigOptions: Any

    def open_stream(self, parsed: TransportUrl, **options: Any) -> Any: ...

    def open_i2c(self, parsed: TransportUrl, **options: Any) -> Any: ...

    def open_can(self, parsed: TransportUrl, **options: Any) -> Any: ...

    def build_rig(self, clock: Any, options: Any = None) -> SimulatedRig: ...


def load_emulator_backend(scheme: str = "emu") -> EmulatorBackend:
    """The emulator plugin for ``scheme``, checked against :class:`EmulatorBackend`."""
    module = load_plugin(scheme)
    missing = [n for n in ("open_stream", "open_i2c", "open_can", "build_rig", "RigOptions") if not hasattr(module, n)]
    if missing:
        raise UnknownBackend(f"plugin {scheme!r} is not an emulator backend: it lacks {', '.join(missing)}")
    return cast(EmulatorBackend, module)


class UrlOpeners:
    """The live openers: transport URLs through the backends (``emu:`` ones on ``clock`` and ``rig``)."""

    def __init__(self, clock: Any, rig: Any = None) -> None:
        self.clock = clock
        self.rig = rig

    def _options(self, url: str) -> dict[str, Any]:
        return {"clock": self.clock, "rig": self.rig} if parse_url(url).scheme == "emu" else {}

    def open_stream(self, url: str) -> Any:
        from firmware_bridge.transport import open_stream

        return open_stream(url, **self._options(url))

    def open_i2c(self, url: str) -> Any:
        from firmware_bridge.transport import open_i2c

        return open_i2c(url, **self._options(url))

    def open_can(self, url: str) -> Any:
        from firmware_bridge.transport import open_can

        return open_can(url, **self._options(url))
