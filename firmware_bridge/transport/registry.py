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
imports ``emulators`` by name.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from importlib import metadata
from types import ModuleType
from typing import Any
from urllib.parse import parse_qsl, urlsplit

from firmware_bridge.errors import UnknownBackend

__all__ = ["TransportUrl", "parse_url", "parse_bool_option", "BYTE_STREAM_BACKENDS", "load_plugin", "plugin_names"]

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
        parts = urlsplit(url)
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
