"""CaptureSession: one pcapng file per run, wired into the bridge's transports and ticks.

The assembly hands every transport it opens to the session, which wraps it in
a tap (:mod:`firmware_bridge.capture.taps`) recording on one interface per bus
or port, reused by name (the robot link re-opened on reconnect, the compass and
the ADC sharing ``i2c-1``)::

    interface   link type          records
    pioneer     250 RTAC serial    each chunk read (in) / written (out)
    i2c-1       209 I2C Linux      each i2c_msg; failed calls as events
    can0        227 SocketCAN      each frame (optionally also a python-can log)
    events      252 UPPER_PDU json session, config, ticks, health, decode drops

Event records (JSON objects with a ``kind``) give replay what the bytes alone
cannot: on a live run the samples a tick consumed depend on real arrival
times, so every tick records its instant and what it consumed::

    {"kind": "session", "clock_ns": ..., "simulated": true}           clock <-> capture time
    {"kind": "ticks", "clock_ns": ..., "null_v": 2.5012,               ticks start, after the
     "compass_offset_deg": 1.4, "config": {...}}                        standstill calibration
    {"kind": "tick", "i": 7, "now": 12.3, "link": "connected",
     "enc": [counter, t_s] | null,   newest encoder sample the feed holds as reference
     "gyro_n": 1234,                 gyro samples pushed so far
     "dpsi": 0.0012 | null,          the gyro increment fused (null: update A skipped)
     "comp": [counter, t_s] | null,  compass reading fused
     "comp_n": 120,                  compass readings pushed so far
     "health": {...}}
    {"kind": "health", "device": "gyro", "state": "stale"}          each change
    {"kind": "decode_drops", "bad_checksum": 1, ...}                 P2OS decoder drops (changes)
"""

from __future__ import annotations

import dataclasses
import logging
import os
from typing import Any

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.taps import CanTap, I2cTap, StreamTap
from firmware_bridge.capture.writer import CaptureWriter
from firmware_bridge.transport.base import ByteStream

__all__ = ["CaptureSession", "EVENTS_INTERFACE"]

log = logging.getLogger(__name__)

EVENTS_INTERFACE = "events"


def _device_config(cfg: Any) -> dict[str, Any]:
    """The config sections replay needs to decode the devices as the live run did."""
    return {name: dataclasses.asdict(getattr(cfg, name)) for name in ("robot", "compass", "gyro", "scheduler")}


class _Ref:
    """A stand-in writer that pins a tap to an interface already registered under the same name."""

    def __init__(self, writer: CaptureWriter, iface_id: int) -> None:
        self._writer = writer
        self._iface_id = iface_id

    def add_interface(self, name: str, linktype: int) -> int:
        return self._iface_id

    def __getattr__(self, name: str) -> Any:
        return getattr(self._writer, name)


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
            session["config"] = _device_config(config)
        self.writer.write_event(self._events, session, t_ns=self.writer.timestamp_ns())

    # -- taps ------------------------------------------------------------------------
    def _writer_for(self, name: str, linktype: int) -> Any:
        if name in self._ifaces:
            iface_id = self._ifaces[name]
            if self.writer.interface(iface_id)[1] != linktype:
                raise ValueError(f"capture interface {name!r} already exists with another link type")
            return _Ref(self.writer, iface_id)
        return self.writer

    def wrap_stream(self, stream: ByteStream, name: str) -> ByteStream:
        """A StreamTap on the serial interface ``name`` (the same interface on every re-open)."""
        tap = StreamTap(stream, self._writer_for(name, lt.LINKTYPE_RTAC_SERIAL), name=name)
        tap._writer = self.writer  # records go to the real writer; the id is the shared one
        self._ifaces[name] = tap.iface_id
        return tap

    def wrap_i2c(self, bus: Any, name: str) -> Any:
        """An I2cTap on interface ``name`` (``i2c-N`` gives bus number N; devices sharing a bus share it)."""
        number = int(name.rsplit("-", 1)[1]) if name.rsplit("-", 1)[-1].isdigit() else 0
        tap = I2cTap(bus, self._writer_for(name, lt.LINKTYPE_I2C_LINUX), bus_number=number, name=name)
        tap._writer = self.writer
        self._ifaces[name] = tap.iface_id
        return tap

    def wrap_can(self, bus: Any, name: str) -> Any:
        """A CanTap on interface ``name`` (and a python-can log when the session has ``can_log``)."""
        tap = CanTap(bus, self._writer_for(name, lt.LINKTYPE_CAN_SOCKETCAN), name=name, log_path=self.can_log)
        tap._writer = self.writer
        self._ifaces[name] = tap.iface_id
        return tap

    # -- ticks -----------------------------------------------------------------------
    def event(self, event: dict[str, Any]) -> None:
        """Record one bridge event (a dict with ``kind``) at the current time."""
        self.writer.write_event(self._events, event)

    def attach_ticks(self, station: Any) -> None:
        """Record every tick of ``station`` (call after the gyro null calibration, before ticks start)."""
        self._station = station
        cfg = station.config
        null_v = None
        if station.gyro_source is not None:
            null_v = station.gyro_source.model.null_v
        config = _device_config(cfg)
        offset = station.compass.heading_offset_deg if station.compass is not None else None
        prior = getattr(station, "gyro_bias_prior", None)
        self.event({"kind": "ticks", "clock_ns": self.clock.now_ns(), "null_v": null_v,
                    "compass_offset_deg": offset, "config": config,
                    "gyro_bias_prior": list(prior) if prior is not None else None})
        station.bridge.on_tick = self._on_tick

    def _on_tick(self, info: dict[str, Any]) -> None:
        st = self._station
        last = st.encoders._last  # the reference sample after this tick's take (None after a reset)
        comp = info["compass"]
        health = info["health"]
        ev: dict[str, Any] = {
            "kind": "tick", "i": info["index"], "now": info["now"], "link": info["link"],
            "enc": None if last is None else [last.counter, last.t_s],
            "gyro_n": st.gyro_feed.received if st.gyro_feed is not None else 0,
            "dpsi": info["dpsi"],
            "comp": None if comp is None else [comp.counter, comp.t_s],
            "comp_n": st.compass_feed.received if st.compass_feed is not None else 0,
            "health": dict(health),
        }
        self.event(ev)
        self.ticks += 1
        for device, state in health.items():
            if self._health.get(device) != state:
                self._health[device] = state
                self.event({"kind": "health", "device": device, "state": state})
        drops = {k: v for k, v in st.robot.decoder.stats.items() if k != "frames" and v}
        decode_errors = st.robot.stats.get("decode_errors", 0)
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
        """Flush and close the file (idempotent; CaptureError if the disk failed)."""
        if self._closed:
            return
        self._closed = True
        if self._station is not None and self._station.bridge.on_tick == self._on_tick:
            self._station.bridge.on_tick = None
        self.writer.close()
