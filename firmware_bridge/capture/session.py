"""CaptureSession: one pcapng file per run, wired into the bridge's transports and ticks.

The station hands every transport it opens to the session, which wraps it in
a tap (:mod:`firmware_bridge.capture.taps`) recording on one interface per bus
or port, reused by name (the robot link re-opened on reconnect, the compass and
the ADC sharing ``i2c-1``)::

    interface   link type          records
    pioneer     250 RTAC serial    each chunk read (in) / written (out)
    i2c-1       209 I2C Linux      each i2c_msg; failed calls as events
    can0        227 SocketCAN      each frame (optionally also a python-can log)
    events      252 UPPER_PDU json session, readers, startup, ticks, health, decode drops

Event records (JSON objects with a ``kind``) give replay what the bytes alone
cannot. The session block, at the start, is what a replay builds the station
from; every tick records its inputs and a digest of its records::

    {"kind": "session", "clock_ns": ..., "simulated": true,          clock <-> capture time, and the
     "config": {"robot": ..., "filter": ...}, "versions": {...}}     config sections that change estimates
    {"kind": "readers", "clock_ns": ...}                             the device readers start
    {"kind": "startup", ...}                                         StartupCalibration (runtime/startup.py)
    {"kind": "modes", "modes": ["ogc"]}                              the modes whose records the ticks digest
    {"kind": "tick", ...}                                            TickInputs + records digest
                                                                     (runtime/tick_inputs.py)
    {"kind": "health", "device": "gyro", "state": "stale"}          each change
    {"kind": "decode_drops", "bad_checksum": 1, ...}                 P2OS decoder drops (changes)
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path
from typing import Any

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.reader import read_capture
from firmware_bridge.capture.taps import CanTap, I2cTap, StreamTap
from firmware_bridge.capture.writer import CaptureWriter
from firmware_bridge.errors import CaptureError, ConfigError
from firmware_bridge.runtime.tick_inputs import TickInputs, inputs_to_event, records_digest
from firmware_bridge.transport.base import ByteStream

__all__ = ["CaptureSession", "EVENTS_INTERFACE", "RECORDED_SECTIONS", "recorded_config", "device_config",
           "first_session", "recorded_modes", "replay_modes"]

log = logging.getLogger(__name__)

EVENTS_INTERFACE = "events"


#: the config sections a replay takes from the capture: what decodes the devices and what changes estimates
RECORDED_SECTIONS = ("robot", "compass", "gyro", "accel", "scheduler", "filter")


def recorded_config(cfg: Any) -> dict[str, Any]:
    """The sections of ``cfg`` that a replay must use as the live run did (:data:`RECORDED_SECTIONS`)."""
    return {name: dataclasses.asdict(getattr(cfg, name)) for name in RECORDED_SECTIONS}


def device_config(cfg: Any, recorded: Any) -> Any:
    """``cfg`` with the sections the capture recorded (:data:`RECORDED_SECTIONS`), validated as a config
    file would be, so that a hostile capture cannot hand the drivers nonsense: CaptureError names the key.
    A capture whose session recorded no ``accel`` section (made before the bridge read one) had no
    accelerometer: it replays without one whatever ``cfg`` says."""
    if not isinstance(recorded, dict):
        return cfg
    if "accel" not in recorded and cfg.accel.enabled:
        cfg = cfg.replace(accel=dataclasses.replace(cfg.accel, enabled=False))
    from firmware_bridge.config import parse_config

    data: dict[str, Any] = {}
    for name in RECORDED_SECTIONS:
        d, cls = recorded.get(name), type(getattr(cfg, name))
        if isinstance(d, dict):
            names = {f.name for f in dataclasses.fields(cls)}
            data[name] = {k: v for k, v in d.items() if k in names}
    try:
        parsed = parse_config(data, "<recorded in the capture>")
    except ConfigError as exc:
        raise CaptureError(f"recorded settings are not usable: {exc}") from None
    return cfg.replace(**{name: getattr(parsed, name) for name in data})


def first_session(path: str | Path) -> dict[str, Any] | None:
    """The session event, which the writer puts right after the interface blocks; CaptureError when it is
    there but its fields are not what the writer writes (``clock_ns`` an integer of int64 range,
    ``simulated`` a boolean, ``config`` a table): a hostile or damaged event is bad input, not a crash."""
    for i, rec in enumerate(read_capture(path)):
        if isinstance(rec.payload, dict) and rec.payload.get("kind") == "session":
            session = rec.payload
            clock_ns = session.get("clock_ns")
            if isinstance(clock_ns, bool) or not isinstance(clock_ns, int) or not -2**63 <= clock_ns < 2**63:
                raise CaptureError(f"session event: clock_ns is not a clock reading in ns: {clock_ns!r:.40}",
                                   path=str(path), offset=rec.offset)
            if not isinstance(session.get("simulated", False), bool):
                raise CaptureError(f"session event: simulated is not true/false: {session.get('simulated')!r:.40}",
                                   path=str(path), offset=rec.offset)
            if not isinstance(session.get("config") or {}, dict):
                raise CaptureError("session event: config is not a table", path=str(path), offset=rec.offset)
            return {**session, "_t_ns": rec.t_ns}
        if i > 16:
            break
    return None


def recorded_modes(path: str | Path) -> list[str] | None:
    """The modes the live run digested in its ticks (its ``modes`` event, written before the first tick),
    or None: a capture made before the bridge recorded them, one whose ticks never started, a list naming
    a mode this build does not know, or a file unreadable before that event (the replay itself then
    reports the damage where it is)."""
    from firmware_bridge.config import FUSION_MODES

    try:
        for rec in read_capture(path):
            payload = rec.payload
            if not isinstance(payload, dict):
                continue
            kind = payload.get("kind")
            if kind == "modes":
                modes = payload.get("modes")
                if (isinstance(modes, list) and modes and all(isinstance(m, str) and m in FUSION_MODES for m in modes)
                        and len(set(modes)) == len(modes)):  # (the names checked first: a list is unhashable)
                    return list(modes)
                return None
            if kind == "tick":
                return None
    except (CaptureError, OSError):
        return None
    return None


def replay_modes(path: str | Path, modes: list[str] | None, default_mode: str) -> list[str]:
    """The modes a replay or an export of the capture at ``path`` runs: ``modes`` when given, else the ones
    the capture recorded (:func:`recorded_modes`), else ``[default_mode]`` (the config's mode)."""
    return list(modes) if modes else (recorded_modes(path) or [default_mode])


def _versions() -> dict[str, str]:
    from firmware_bridge import __version__

    return {"firmware_bridge": __version__}


class CaptureSession:
    """Owns one :class:`CaptureWriter`; wraps transports; records ticks for replay."""

    def __init__(self, path: str | os.PathLike[str], *, clock: Any, threaded: bool = True,
                 max_bytes: int | None = None, can_log: str | None = None,
                 flush_interval_s: float = 0.5, fsync: bool = False, config: Any = None) -> None:
        self.path = str(path)
        self.clock = clock
        self.can_log = can_log
        self.writer = CaptureWriter(path, clock=clock, threaded=threaded, max_bytes=max_bytes,
                                    flush_interval_s=flush_interval_s, fsync=fsync)
        self._ifaces: dict[str, int] = {}
        self._events = self.writer.add_interface(EVENTS_INTERFACE, lt.LINKTYPE_WIRESHARK_UPPER_PDU)
        self._station: Any = None
        self._health: dict[str, str] = {}
        self._drops: dict[str, int] = {}
        self.ticks = 0
        self._closed = False
        clock_ns = clock.now_ns()
        session: dict[str, Any] = {"kind": "session", "clock_ns": clock_ns,
                                   "simulated": bool(getattr(clock, "simulated", False))}
        if config is not None:
            session["config"] = recorded_config(config)
        session["versions"] = _versions()
        self.writer.write_event(self._events, session, t_ns=self.writer.timestamp_ns())

    # -- taps ------------------------------------------------------------------------
    # The writer gives a name registered before its interface again: one interface per name.
    def wrap_stream(self, stream: ByteStream, name: str) -> ByteStream:
        """A StreamTap on the serial interface ``name`` (the same interface on every re-open)."""
        tap = StreamTap(stream, self.writer, name=name)
        self._ifaces[name] = tap.iface_id
        return tap

    def wrap_i2c(self, bus: Any, name: str) -> Any:
        """An I2cTap on interface ``name`` (``i2c-N`` gives bus number N; devices sharing a bus share it)."""
        number = int(name.rsplit("-", 1)[1]) if name.rsplit("-", 1)[-1].isdigit() else 0
        tap = I2cTap(bus, self.writer, bus_number=number, name=name)
        self._ifaces[name] = tap.iface_id
        return tap

    def wrap_can(self, bus: Any, name: str) -> Any:
        """A CanTap on interface ``name`` (and a python-can log when the session has ``can_log``)."""
        tap = CanTap(bus, self.writer, name=name, log_path=self.can_log)
        self._ifaces[name] = tap.iface_id
        return tap

    # -- ticks -----------------------------------------------------------------------
    def event(self, event: dict[str, Any]) -> None:
        """Record one bridge event (a dict with ``kind``) at the current time."""
        self.writer.write_event(self._events, event)

    def attach_ticks(self, station: Any) -> None:
        """Record every tick of ``station`` from now on (its start-up is recorded by ``apply_startup``)."""
        if self._station is station:
            return
        self._station = station
        self.event({"kind": "modes", "modes": list(station.modes)})
        station.bridge.tick_listeners.append(self._on_tick)

    def _on_tick(self, inputs: TickInputs, records: list[dict[str, Any]]) -> None:
        self.event(inputs_to_event(inputs, records_digest(records)))
        self.ticks += 1
        for device, state in inputs.health.items():
            if self._health.get(device) != state:
                self._health[device] = state
                self.event({"kind": "health", "device": device, "state": state})
        robot = self._station.robot
        drops = {k: v for k, v in robot.decoder.stats.items() if k != "frames" and v}
        decode_errors = robot.stats.get("decode_errors", 0)
        if decode_errors:
            drops["decode_errors"] = decode_errors
        if drops != self._drops:
            self._drops = drops
            self.event({"kind": "decode_drops", **drops})

    # -- lifecycle -------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Writer statistics (records, bytes, dropped, files, queued) plus ticks recorded."""
        return {**self.writer.stats, "ticks": self.ticks, "interfaces": sorted(self._ifaces)}

    def close(self) -> None:
        """Flush and close the file (idempotent; OutputFailed if the disk failed)."""
        if self._closed:
            return
        self._closed = True
        if self._station is not None and self._on_tick in self._station.bridge.tick_listeners:
            self._station.bridge.tick_listeners.remove(self._on_tick)
        self.writer.close()
