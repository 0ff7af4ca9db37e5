"""Swappable transports: a byte stream shaped like pyserial's ``Serial``, an I2C
bus shaped like smbus2's ``SMBus``, and CAN as python-can's ``BusABC`` itself.

Open any of them from a URL (see :mod:`firmware_bridge.transport.registry`)::

    open_stream("serial:///dev/ttyS0?baud=9600")
    open_stream("tcp://127.0.0.1:8101")
    open_i2c("i2c:1")
    open_can("can:socketcan:can0")
    open_stream("emu:pioneer", clock=clock)     # in-process emulator, via entry point
"""

from __future__ import annotations

import importlib
from typing import Any

from firmware_bridge.errors import UnknownBackend
from firmware_bridge.transport.base import ByteStream
from firmware_bridge.transport.registry import BYTE_STREAM_BACKENDS, load_plugin, parse_url

__all__ = ["ByteStream", "open_stream", "open_i2c", "open_can", "parse_url"]


def open_stream(url: str, **options: Any) -> ByteStream:
    """Open a byte stream from ``url``. Unknown schemes raise UnknownBackend listing the valid ones."""
    parsed = parse_url(url)
    if parsed.scheme in BYTE_STREAM_BACKENDS:
        module_name, factory = BYTE_STREAM_BACKENDS[parsed.scheme]
        return getattr(importlib.import_module(module_name), factory)(parsed, **options)
    if parsed.scheme in ("i2c", "can"):
        raise UnknownBackend(f"{url!r} is a {parsed.scheme} bus, not a byte stream", port=url)
    plugin = load_plugin(parsed.scheme)
    if not hasattr(plugin, "open_stream"):
        raise UnknownBackend(f"backend {parsed.scheme!r} provides no byte streams", port=url)
    return plugin.open_stream(parsed, **options)


def open_i2c(url: str, **options: Any) -> Any:
    """Open an I2C bus (an object with smbus2's ``SMBus`` surface) from ``url``."""
    parsed = parse_url(url)
    if parsed.scheme == "i2c":
        from firmware_bridge.transport.i2c import open_smbus

        return open_smbus(parsed, **options)
    plugin = load_plugin(parsed.scheme)
    if not hasattr(plugin, "open_i2c"):
        raise UnknownBackend(f"backend {parsed.scheme!r} provides no I2C bus", port=url)
    return plugin.open_i2c(parsed, **options)


def open_can(url: str, **options: Any) -> Any:
    """Open a python-can bus from ``url`` (``can:INTERFACE:CHANNEL``)."""
    parsed = parse_url(url)
    if parsed.scheme == "can":
        from firmware_bridge.transport.can_bus import open_can_bus

        return open_can_bus(parsed, **options)
    plugin = load_plugin(parsed.scheme)
    if not hasattr(plugin, "open_can"):
        raise UnknownBackend(f"backend {parsed.scheme!r} provides no CAN bus", port=url)
    return plugin.open_can(parsed, **options)
