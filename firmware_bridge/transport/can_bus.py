"""CAN backend: ``can:INTERFACE:CHANNEL[?option=value...]`` -> a python-can ``BusABC``.

Examples::

    can:virtual:gyro                    python-can's in-process virtual bus, channel "gyro"
    can:socketcan:can0?bitrate=500000
    can:pcan:PCAN_USBBUS1?bitrate=500000
    can:slcan:/dev/ttyACM0?bitrate=500000&tty_baudrate=115200

The CAN contract *is* python-can's ``BusABC`` (send/recv/shutdown, Notifier,
listeners); this module only parses the URL, checks the interface against
python-can's own ``VALID_INTERFACES`` and translates failures to the project's
error tree. python-can is imported here (and in the CAN gyro source) only.
"""

from __future__ import annotations

import errno
from typing import TYPE_CHECKING, Any

from firmware_bridge.errors import BusError, PortNotFound, TransportError, UnknownBackend
from firmware_bridge.transport.registry import TransportUrl

if TYPE_CHECKING:
    from firmware_bridge.protocols.can_frames import CanFrame

__all__ = ["open_can_bus", "can_settings", "to_message", "URL_OPTIONS"]


def _to_bool(text: str) -> bool:
    lowered = text.strip().lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"not a boolean: {text!r}")


#: URL query options and how to convert them; anything else is refused.
URL_OPTIONS: dict[str, Any] = {
    "bitrate": int,
    "data_bitrate": int,
    "fd": _to_bool,
    "receive_own_messages": _to_bool,
    "preserve_timestamps": _to_bool,
    "rx_queue_size": int,
    "tty_baudrate": int,
    "sleep_after_open": float,
}


def _split_target(parsed: TransportUrl) -> tuple[str, str]:
    interface, sep, channel = parsed.target.partition(":")
    if not sep or not interface or not channel:
        raise UnknownBackend(f"CAN URL {parsed.raw!r} must be can:INTERFACE:CHANNEL, e.g. can:virtual:gyro "
                             "or can:socketcan:can0", port=parsed.raw)
    return interface.lower(), channel


def can_settings(parsed_url: TransportUrl, **opts: Any) -> tuple[str, str, dict[str, Any]]:
    """``(interface, channel, can.Bus keyword arguments)`` of ``can:INTERFACE:CHANNEL``, checked
    without opening the bus (UnknownBackend naming the URL when the interface or an option is wrong)."""
    import can

    interface, channel = _split_target(parsed_url)
    valid = sorted(can.interfaces.VALID_INTERFACES)
    if interface not in valid:
        raise UnknownBackend(f"unknown CAN interface {interface!r}; python-can knows: {', '.join(valid)}",
                             port=parsed_url.raw)
    kwargs: dict[str, Any] = {}
    allowed = sorted([*URL_OPTIONS, "can_filters"])
    for key, text in parsed_url.options.items():
        if key not in URL_OPTIONS:
            raise UnknownBackend(f"unknown CAN option {key!r}; valid: {', '.join(sorted(URL_OPTIONS))}",
                                 port=parsed_url.raw)
        try:
            kwargs[key] = URL_OPTIONS[key](text)
        except ValueError as exc:
            raise UnknownBackend(f"bad value for CAN option {key!r}: {exc}", port=parsed_url.raw) from exc
    for key, value in opts.items():
        if key not in allowed:
            raise UnknownBackend(f"unknown CAN option {key!r}; valid: {', '.join(allowed)}", port=parsed_url.raw)
        kwargs[key] = value
    return interface, channel, kwargs


def open_can_bus(parsed_url: TransportUrl, **opts: Any) -> Any:
    """Open ``parsed_url`` with ``can.Bus(interface=..., channel=...)``.

    URL options (see :data:`URL_OPTIONS`) and keyword ``opts`` are merged (keywords
    win); ``can_filters`` may also be passed as a keyword. Unknown interface or
    option -> :class:`UnknownBackend` listing the valid ones; a backend that
    fails to open -> :class:`BusError` (or :class:`PortNotFound`) naming the channel.
    """
    import can

    interface, channel, kwargs = can_settings(parsed_url, **opts)
    port = f"{interface}:{channel}"
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except TransportError:
        raise
    except (can.CanError, OSError, ImportError, ValueError) as exc:
        if isinstance(exc, OSError) and exc.errno == errno.ENOENT:
            raise PortNotFound(f"no such CAN device ({exc})", port=port, errno=exc.errno) from exc
        # CanInterfaceNotImplementedError (missing driver library) is a CanError too.
        raise BusError(f"cannot open CAN channel: {exc}", port=port) from exc


def to_message(frame: CanFrame) -> Any:
    """The python-can ``Message`` (classic CAN data frame) that sends one of the codec's frames."""
    import can

    return can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=frame.is_extended_id)


def to_recorded_message(t_s: float, frame: Any) -> Any:
    """The python-can ``Message`` a bus received, from a recorded frame (``capture.linktypes.SocketCanRecord``:
    its flags, FD, RTR with its requested length), stamped ``t_s``."""
    import can

    return can.Message(timestamp=t_s, arbitration_id=frame.arbitration_id, data=frame.data,
                       is_extended_id=frame.is_extended, is_remote_frame=frame.is_remote, is_error_frame=frame.is_error,
                       is_fd=frame.is_fd, dlc=frame.dlc if frame.is_remote and frame.dlc is not None else len(frame.data),
                       check=False)
