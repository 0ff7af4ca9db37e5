"""Replay a capture: the station of ``build_station``, on transports that hand back the recorded traffic.

Each record, in file order and at its instant (a SimClock), goes to its replay transport
and the one read it answers runs at once, as the live run did it::

    pioneer in -> ReplayStream -> robot.service()     i2c-1 r/w -> ReplayI2cBus -> that device's read
    can0 in    -> ReplayCanBus -> the CAN gyro's pump events    -> readers, startup, link, tick, stop

No reader runs on a timer (a read that found nothing changed nothing and left no
record); the robot's driver also runs where its state changed (``link`` events).
A simulated capture's ticks recompute their inputs (``bridge.gather``) and compare
them with the recorded ones; a real-time capture's ticks step on the recorded
inputs (``bridge.step``), and the gyro integral recomputed from the bytes is
compared with the one fused. ``ReplayResult.identical_to_capture`` compares every
tick's records with the digest its tick event carries: checked, not assumed.
"""

from __future__ import annotations

import errno
import time
from collections import defaultdict, deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.pcapng import EPB_INBOUND, EPB_OUTBOUND
from firmware_bridge.capture.reader import RawRecords
from firmware_bridge.capture.replay_result import ReplayResult
from firmware_bridge.capture.session import device_config, first_session, replay_modes
from firmware_bridge.config import ACCEL_MODES, BridgeConfig
from firmware_bridge.errors import BridgeError, CaptureError, DecodeError, TransportClosed
from firmware_bridge.runtime.assembly import CAN_IFACE, ROBOT_IFACE, build_station
from firmware_bridge.runtime.clock import SimClock
from firmware_bridge.runtime.scheduler import Tick
from firmware_bridge.runtime.startup import StartupCalibration
from firmware_bridge.runtime.tick_inputs import TickInputs, inputs_from_event, inputs_to_event, records_digest
from firmware_bridge.transport.base import ByteStream
from firmware_bridge.transport.can_bus import to_recorded_message

__all__ = ["ReplayResult", "ReplayStream", "ReplayI2cBus", "ReplayCanBus", "ReplayOpeners", "CaptureReplay",
           "replay_capture"]

_UNSEEN: Any = object()
#: a record handler: (t_ns, data, EPB flags, comment)
_Handler = Callable[[int, bytes, "int | None", "str | None"], None]


# -- replay transports ------------------------------------------------------------------------------
class ReplayStream(ByteStream):
    """The robot's port: each recorded inbound chunk is what the next read returns; writes are counted.
    :meth:`fail_next_read` makes the next read raise TransportClosed, as the live port did."""

    def __init__(self, port: str = "replay:pioneer") -> None:
        super().__init__(port, timeout=0.0)
        self._buf = bytearray()
        self._fail = False
        self.written = 0

    def feed(self, data: bytes) -> None:
        self._buf += data

    def fail_next_read(self) -> None:
        self._fail = True

    def reopen(self) -> ReplayStream:
        self._closed = False
        return self

    def _read_internal(self, size: int, timeout: float | None) -> bytes:
        out = bytes(self._buf[:size])
        del self._buf[:size]
        return out

    def _write_internal(self, data: bytes) -> None:
        self.written += len(data)

    def _in_waiting_internal(self) -> int:
        if self._fail:
            self._fail = False
            raise TransportClosed("the port failed here in the recorded run", port=self.port)
        return len(self._buf)


class ReplayI2cBus:
    """An smbus2-shaped bus answering each read with the next recorded one at that address: a recorded
    failure re-raises its errno; nothing recorded, or another register or length, is EIO and counted in
    ``mismatches``. Writes went to the device live: here they are counted and dropped."""

    def __init__(self) -> None:
        self._reads: defaultdict[int, deque[tuple[int | None, bytes | int]]] = defaultdict(deque)
        self._register: dict[int, int] = {}
        self.mismatches = self.writes = 0

    def record_write(self, address: int, data: bytes) -> None:
        if len(data) == 1:  # a register pointer: the next read at this address is of that register
            self._register[address] = data[0]

    def record_read(self, address: int, data: bytes | int) -> None:
        """A recorded read's data, or (an int) the errno of a recorded failure."""
        self._reads[address].append((self._register.pop(address, None), data))

    @property
    def unused(self) -> int:
        """Recorded reads no driver call asked for."""
        return sum(len(q) for q in self._reads.values())

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, force: bool | None = None) -> list[int]:
        q = self._reads.get(i2c_addr)
        reg, data = q.popleft() if q else (None, b"")
        if isinstance(data, int):
            raise OSError(data, f"recorded failure at 0x{i2c_addr:02x}")
        if (reg is not None and reg != register) or len(data) != length:
            self.mismatches += 1
            raise OSError(errno.EIO, f"replay: no recorded read of {length} bytes of register {register} "
                                     f"at 0x{i2c_addr:02x}")
        return list(data)

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        return self.read_i2c_block_data(i2c_addr, register, 1)[0]

    def _write(self, i2c_addr: int, register: int, data: Any, force: bool | None = None) -> None:
        self.writes += 1

    write_i2c_block_data = write_byte_data = _write

    def close(self) -> None:
        """Nothing to release."""


class ReplayCanBus:
    """A python-can-shaped bus: each recorded inbound frame is what the next ``recv`` returns."""

    channel_info = "replay:can0"

    def __init__(self) -> None:
        self._frames: deque[tuple[int, lt.SocketCanRecord]] = deque()

    def feed(self, t_ns: int, frame: lt.SocketCanRecord) -> None:
        self._frames.append((t_ns, frame))

    def recv(self, timeout: float | None = None) -> Any:
        if not self._frames:
            return None
        t_ns, frame = self._frames.popleft()
        return to_recorded_message(t_ns / 1e9, frame)

    def send(self, msg: Any, timeout: float | None = None) -> None:
        """Frames went to the bus live; in a replay there is nothing to send to."""

    def shutdown(self) -> None:
        """Nothing to release."""


class ReplayOpeners:
    """:class:`~firmware_bridge.transport.registry.TransportOpeners` that hand back a capture."""

    def __init__(self) -> None:
        self.stream, self.i2c, self.can = ReplayStream(), ReplayI2cBus(), ReplayCanBus()

    def open_stream(self, url: str) -> ReplayStream:
        return self.stream.reopen()

    def open_i2c(self, url: str) -> ReplayI2cBus:
        return self.i2c

    def open_can(self, url: str) -> ReplayCanBus:
        return self.can


# -- the engine ---------------------------------------------------------------------------------------
class CaptureReplay:
    """One replay of one capture file (see the module docstring)."""

    def __init__(self, path: str | Path, cfg: BridgeConfig, *, modes: list[str] | None = None,
                 on_record: Callable[[dict[str, Any]], None] | None = None, use_recorded: bool | None = None,
                 realtime: bool = False, progress: Callable[[int, int], None] | None = None) -> None:
        self.path, self.on_record, self.realtime, self.progress = str(path), on_record, realtime, progress
        self.result = res = ReplayResult()
        session = first_session(path)
        if session is None:
            res.warnings.append(f"{self.path}: no session event; times start at the first record "
                                "and devices are decoded with the given config")
        self._offset_ns: int | None = None if session is None else int(session["clock_ns"]) - int(session["_t_ns"])
        simulated = bool(session.get("simulated")) if session else False
        self.use_recorded = (not simulated) if use_recorded is None else use_recorded
        res.recomputed = not self.use_recorded
        self.cfg = device_config(cfg, session.get("config") if session else None)
        modes = replay_modes(path, modes, cfg.filter.mode)  # else the live run's (its ``modes`` event)
        wanting = [m for m in modes if m in ACCEL_MODES]  # update C (oga, ogca)
        if wanting and not self.cfg.accel.enabled:
            raise CaptureError(f"mode {wanting[0]} needs the accelerometer, and this capture has none "
                               "(recorded without [accel] enabled)", path=self.path)
        self.clock, self.openers = SimClock(), ReplayOpeners()
        try:
            self.station = build_station(self.cfg, self.clock, modes=modes,
                                         openers=self.openers, on_record=self._out)
        except (TypeError, ValueError) as exc:
            raise CaptureError(f"the recorded device settings are not usable: {exc}", path=self.path) from None
        self._started = False

    def _out(self, rec: dict[str, Any]) -> None:
        self.result.records += 1
        self.result.final[rec["mode"]] = rec
        if self.on_record is not None:
            self.on_record(rec)

    def _on_event(self, ev: dict[str, Any]) -> None:
        kind, st, res = ev.get("kind"), self.station, self.result
        if kind in ("readers", "startup", "link", "tick") and not self._started:
            self._started = True
            st.robot.start()
        if kind == "tick":
            if st.startup is None:
                st.apply_startup(st.current_startup())
            if self.use_recorded:  # a real-time capture: the inputs the live tick had
                inputs = inputs_from_event(ev)
                records = st.bridge.step(inputs)
                self._check_gyro(inputs)
            else:  # lockstep: recompute them from the replayed feeds, then compare them with the event
                now = ev["now"]
                if type(now) is not float or type(ev["i"]) is not int:
                    inputs_from_event(ev)  # raises DecodeError naming the field
                inputs = st.bridge.gather(Tick(ev["i"], now, now, st.scheduler.period_s))
                if inputs_to_event(inputs, ev.get("est")) != ev:  # equal: the recorded event is well-formed too
                    res.stats["tick_inputs_differing"] += inputs_from_event(ev) != inputs  # else DecodeError
                records = st.bridge.step(inputs)
            res.ticks += 1
            if res.first_tick_s is None:
                res.first_tick_s = inputs.now_s
            if isinstance(ev.get("est"), str) and not res.other_modes:
                res.ticks_compared += 1
                res.ticks_differing += ev["est"] != records_digest(records)
        elif kind == "link":  # the driver changed state here (a timeout, a failed port): run it here
            if ev.get("state") == "lost" and ev.get("transport_closed") is True:
                self.openers.stream.fail_next_read()
            st.robot.service()
        elif kind == "modes":  # the live run's modes: its digests are of their records
            recorded = ev.get("modes")
            if isinstance(recorded, list) and recorded != st.modes and not res.other_modes:
                res.other_modes = True
                shown = ",".join(str(m) for m in recorded)
                res.warnings.append(f"{self.path}: recorded with modes {shown}, replayed with "
                                    f"{','.join(st.modes)}: the records are not compared with the capture's "
                                    f"(--modes {shown} compares them)")
        elif kind == "startup" and st.startup is None:
            st.apply_startup(StartupCalibration.from_event(ev))
        elif kind == "stop":
            st.stop()

    def _check_gyro(self, inputs: TickInputs) -> None:
        inc = inputs.increment
        if inc is not None and inc.t1_s > inc.t0_s:
            gyro = self.station.bridge.gyro
            if gyro is not None and gyro.received != inputs.gyro_samples:
                # the live feed had another count of samples at its gather than the capture holds before the
                # tick: a sample read (and captured) before the tick reached the feed after it (a loaded
                # machine); the two integrals are over different samples, so they are counted, not compared
                self.result.stats["dpsi_ticks_other_samples"] += 1
                return
            self.result.compare_gyro(self.station.bridge.gyro_increment(inc.t0_s, inc.t1_s), inputs.dpsi_rad)

    def run(self) -> ReplayResult:
        """Each record, in file order, at its instant: into its replay transport, then the read it answers."""
        res, clock, st = self.result, self.clock, self.station
        records = RawRecords(self.path, progress=self.progress, realtime=self.realtime)
        files = iter(records)
        handlers: dict[tuple[int, int], _Handler | None] = {}
        advance, now_ns = clock.advance_ns, clock.now_ns
        handler: _Handler | None = None
        offset_ns = self._offset_ns  # recorded instant + offset = the replay clock's (the hot loop's local)
        first_ns = last_ns = None
        n, path, at = 0, self.path, 0
        wall0 = time.perf_counter()
        try:
            for file_no, path, packets in files:
                last_iface: Any = None
                for iface, t, data, flags, comment, at in packets:
                    n += 1
                    last_ns = t
                    if iface is not last_iface:  # consecutive records mostly share an interface
                        last_iface, key = iface, (file_no, iface.index)  # interface ids are per file
                        if (handler := handlers.get(key, _UNSEEN)) is _UNSEEN:
                            handler = handlers[key] = self._handler_for(iface)
                        if first_ns is None:
                            first_ns = t
                    if handler is None:
                        continue
                    if offset_ns is None:
                        offset_ns = self._offset_ns = -t
                    t += offset_ns
                    if (dt := t - now_ns()) > 0:  # a record stamped before its predecessor counts as of then
                        advance(dt)
                    try:
                        handler(t, data, flags, comment)
                    except DecodeError as exc:
                        res.bad("undecodable_records", f"{path} at offset {at}: {iface.name}: {exc}")
                    except (BridgeError, ValueError, TypeError, KeyError, IndexError, OverflowError,
                            RuntimeError) as exc:
                        res.bad("bad_records", f"{path} at offset {at}: record not replayed: {exc!r}")
        except CaptureError as exc:
            if res.ticks == 0 and n <= 1:
                raise
            res.warnings.append(f"stopped early: {exc}")
        files.close()  # a file that stopped early: its reader's warnings are collected now
        res.warnings.extend(records.warnings)
        res.wall_s = time.perf_counter() - wall0
        if first_ns is not None and last_ns is not None:
            res.duration_s = (last_ns - first_ns) / 1e9
        res.finish(i2c_mismatches=self.openers.i2c.mismatches, i2c_unused_reads=self.openers.i2c.unused,
                   p2os=st.robot.decoder.stats)
        if res.ticks == 0:
            res.warnings.append(f"{self.path}: no recorded ticks (the run ended or was killed before they started)")
        return res

    def _handler_for(self, iface: Any) -> _Handler | None:
        kind, name, st = iface.linktype, iface.name, self.station
        if kind == lt.LINKTYPE_I2C_LINUX:
            return self._i2c_handler(name)
        if kind == lt.LINKTYPE_RTAC_SERIAL and name == ROBOT_IFACE:
            feed, service = self.openers.stream.feed, st.robot.service

            def on_serial(t: int, data: bytes, flags: int | None, comment: str | None) -> None:
                if flags is not None and flags & 3 == EPB_INBOUND:
                    if len(data) < lt.RTAC_HEADER_LEN:
                        raise DecodeError(f"RTAC serial record of {len(data)} bytes is shorter than its header")
                    feed(data[lt.RTAC_HEADER_LEN:])
                    service()
            return on_serial
        if kind == lt.LINKTYPE_CAN_SOCKETCAN:
            can_feed, pump = self.openers.can.feed, st.on_arrival(CAN_IFACE)

            def on_can(t: int, data: bytes, flags: int | None, comment: str | None) -> None:
                if flags is None or flags & 3 != EPB_OUTBOUND:
                    can_feed(t, lt.decode_can(data))
                    if pump is not None:
                        pump()
            return on_can
        if kind == lt.LINKTYPE_WIRESHARK_UPPER_PDU:
            def on_event(t: int, data: bytes, flags: int | None, comment: str | None) -> None:
                ev = lt.decode_event(data) if data[:len(lt.EVENT_PREFIX)] == lt.EVENT_PREFIX else None  # DecodeError:
                try:  # not JSON, an undecodable record
                    self._on_event(ev) if isinstance(ev, dict) else None
                except DecodeError as exc:  # JSON, but not a usable event
                    self.result.bad("bad_records", f"{self.path}: {ev.get('kind')!r} event not replayed: {exc}")
            return on_event
        if kind != lt.LINKTYPE_RTAC_SERIAL:  # other serial interfaces (a pass-through's) are not the robot's
            self.result.warnings.append(f"{self.path}: interface {name!r} has link type {kind}, which is not replayed")
        return None

    def _i2c_handler(self, name: str) -> _Handler:
        bus, stats, on_arrival = self.openers.i2c, self.result.stats, self.station.on_arrival
        steps: dict[int, Callable[[], None] | None] = {}
        event_record, m_rd = lt.I2C_EVENT_RECORD, lt.I2C_M_RD
        register, reads = bus._register, bus._reads  # the bus of this module: its recording, inlined (hot path)

        def on_i2c(t: int, data: bytes, flags: int | None, comment: str | None) -> None:
            n = len(data)
            if n >= 6 and not data[0] & event_record:  # a data record (nearly all of them)
                addr = data[5] >> 1
                if not data[4] & m_rd:
                    if n == 7:  # a register pointer: the next read at this address is of that register
                        register[addr] = data[6]
                    return None
                reads[addr].append((register.pop(addr, None), data[6:]))
            elif n < 5 or not data[0] & event_record:
                raise DecodeError(f"I2C record of {n} bytes is too short for its header and address")
            elif (failure := lt.i2c_failure(data, comment)) is None:  # a failed call the tap could not attribute
                stats["i2c_events_unattributed"] += 1
                return None
            else:
                addr, err = failure
                stats["i2c_errors"] += 1
                bus.record_read(addr, err)
            step = steps.get(addr, on_i2c)
            if step is on_i2c:  # first read at this address: which device's read it answers
                step = steps[addr] = on_arrival(name, addr)
            if step is None:
                stats["i2c_other_device"] += 1
            else:
                step()
            return None
        return on_i2c


def replay_capture(path: str | Path, cfg: BridgeConfig, *, modes: list[str] | None = None,
                   on_record: Callable[[dict[str, Any]], None] | None = None,
                   use_recorded: bool | None = None, realtime: bool = False,
                   progress: Callable[[int, int], None] | None = None) -> ReplayResult:
    """Replay ``path`` (a pcapng capture, rotated successors included) and return the result."""
    return CaptureReplay(path, cfg, modes=modes, on_record=on_record, use_recorded=use_recorded,
                         realtime=realtime, progress=progress).run()
