"""Check a transport URL as its opener would parse it, without opening anything.

``check_url(url, "stream" | "i2c" | "can")`` runs the same parsing as
:func:`~firmware_bridge.transport.open_stream` / ``open_i2c`` / ``open_can``
(each backend's ``*_settings`` function, which its opener calls first): the
scheme, the options and their values. A mistake raises
:class:`~firmware_bridge.errors.UnknownBackend` naming the URL, exactly as
``run`` would, only sooner. Whether the device exists (``/dev/ttyUSB9``,
``i2c:9``) is found only by opening it, which is ``run``'s business.

A plugin scheme (``emu:``) is checked by the plugin's own ``check_url(parsed, kind)``
when it provides one; else only that it provides that kind of transport.
"""

from __future__ import annotations

from typing import Literal

from firmware_bridge.errors import UnknownBackend, with_article
from firmware_bridge.transport.registry import BYTE_STREAM_BACKENDS, TransportUrl, load_plugin, parse_url

__all__ = ["check_url", "kind_name", "Kind"]

Kind = Literal["stream", "i2c", "can"]
_OPENER = {"stream": "open_stream", "i2c": "open_i2c", "can": "open_can"}
_WHAT = {"stream": "byte stream", "i2c": "I2C bus", "can": "CAN bus"}


def check_url(url: str, kind: Kind) -> TransportUrl:
    """Parse and check ``url`` as a ``kind`` transport; returns the parsed URL."""
    parsed = parse_url(url)
    if kind == "stream" and parsed.scheme in BYTE_STREAM_BACKENDS:
        if parsed.scheme == "tcp":
            from firmware_bridge.transport.tcp import tcp_settings

            tcp_settings(parsed)
        else:
            from firmware_bridge.transport.serial_port import serial_settings

            serial_settings(parsed)
        return parsed
    if kind == "i2c" and parsed.scheme == "i2c":
        from firmware_bridge.transport.i2c import smbus_settings

        smbus_settings(parsed)
        return parsed
    if kind == "can" and parsed.scheme == "can":
        from firmware_bridge.transport.can_bus import can_settings

        can_settings(parsed)
        return parsed
    if parsed.scheme in ("i2c", "can") or parsed.scheme in BYTE_STREAM_BACKENDS:
        raise UnknownBackend(f"{url!r} is {with_article(_scheme_kind(parsed.scheme))}, not {kind_name(kind)}",
                             port=url)
    plugin = load_plugin(parsed.scheme)  # UnknownBackend listing the schemes when there is no such plugin
    if not hasattr(plugin, _OPENER[kind]):
        raise UnknownBackend(f"backend {parsed.scheme!r} provides no {_WHAT[kind]}", port=url)
    check = getattr(plugin, "check_url", None)
    if check is not None:
        check(parsed, kind)
    return parsed


def kind_name(kind: Kind) -> str:
    """What a ``kind`` of transport is called in messages, with its article ("an I2C bus")."""
    return with_article(_WHAT[kind])


def _scheme_kind(scheme: str) -> str:
    return {"i2c": _WHAT["i2c"], "can": _WHAT["can"]}.get(scheme, _WHAT["stream"])
