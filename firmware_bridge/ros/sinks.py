"""The ROS 2 sinks: an MCAP file (rosbag2's layout) and a live Foxglove WebSocket server.

Both are :class:`~firmware_bridge.runtime.sinks.Sink` s in the run's
:class:`~firmware_bridge.runtime.sinks.SinkSet`, so they follow its discipline:
the tick's ``emit`` and the readers' ``submit`` (raw samples) only queue, the
sink's own thread converts (:mod:`firmware_bridge.ros.convert`), encodes (CDR,
by ``mcap-ros2-support`` from the schema text in :mod:`firmware_bridge.ros.schemas`)
and writes; a full queue drops and counts. Items are a record (a dict, the
JSON-lines schema) or ``(kind, sample)`` with kind ``gyro``, ``compass``,
``encoder`` or ``truth``.

:class:`McapSink` writes with the ``mcap`` package: profile ``ros2``, schemas
``ros2msg``, messages ``cdr``, zstd chunks, every schema and channel registered
at open. In real time the chunk in progress is closed and flushed to the file
about once a second (``chunk_period_s``), so a ``kill -9`` loses at most that
much: what is on disk is whole chunks (the ``mcap`` tools recover them).
:class:`FoxgloveSink` serves the same channels with ``foxglove-sdk`` (its Rust
server queues per client and drops for a client that does not read; logging
never waits for a client); nothing is encoded for a topic no client subscribes to.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Mapping
from typing import Any

from firmware_bridge.errors import BridgeError, UsageError
from firmware_bridge.ros.convert import RosConverter, TopicPlan
from firmware_bridge.ros.schemas import full_text
from firmware_bridge.runtime.sinks import Sink, parse_host_port

__all__ = ["RosSink", "McapSink", "FoxgloveSink", "FOXGLOVE_DEFAULT_PORT"]

log = logging.getLogger(__name__)

FOXGLOVE_DEFAULT_PORT = 8765


def _cdr_encoders() -> Callable[[str, str], Callable[[Any], bytes]]:
    # the encoder mcap-ros2-support's own Writer.write_message builds from the schema text; taken
    # directly so that one encoding serves the file and the WebSocket, and the file writer can
    # close chunks on a timer (mcap_ros2.writer.Writer does not expose the mcap writer's flush)
    # a module of the package that is not its documented API: pyproject.toml bounds the version to the
    # series it was tested with, and a release that moved it is one clear line, not a traceback
    try:
        from mcap_ros2._dynamic import serialize_dynamic
    except ImportError as exc:
        raise UsageError(f"the installed mcap-ros2-support has no CDR encoder where this version expects it "
                          f"({exc}); install mcap-ros2-support>=0.6,<0.7") from None

    def encoder(type_name: str, text: str) -> Callable[[Any], bytes]:
        return serialize_dynamic(type_name, text)[type_name]

    return encoder


class RosSink(Sink):
    """Common part: items -> messages -> CDR bytes -> :meth:`_publish`."""

    name = "ros"

    def __init__(self, plan: TopicPlan, *, gyro_rate_var_rad2_s2: float, compass_var_rad2: float,
                 status_period_s: float = 5.0) -> None:
        super().__init__()
        self.plan = plan
        self.topics = plan.topics()
        self.converter = RosConverter(plan, gyro_rate_var_rad2_s2=gyro_rate_var_rad2_s2,
                                      compass_var_rad2=compass_var_rad2, status_period_s=status_period_s)
        make = _cdr_encoders()
        self._encode = {t: make(t, full_text(t)) for t in set(self.topics.values())}
        self.messages = 0
        self._session: Callable[[], Mapping[str, str]] | None = None
        self._closed = False

    def start_session(self, *, clock_offset_ns: int, clock: Mapping[str, str],
                      session: Callable[[], Mapping[str, str]] | None = None,
                      status: Callable[[], Mapping[str, Mapping[str, Any]]] | None = None) -> None:
        """Before the first item: the stamp offset (clock -> wall time), the clock's description, the
        session block (called once, at the first record: the start-up calibration is done by then) and
        the extra diagnostics (called at each status period)."""
        self.converter.offset_ns = clock_offset_ns
        self.converter.status_source = status
        self._session = session
        self._write_metadata("clock", clock)

    def write(self, record: Any) -> None:
        if self._closed:
            return
        if isinstance(record, Mapping):
            if self._session is not None:
                session, self._session = self._session, None
                self._write_metadata("session", session())
            outs = self.converter.record(record)
        else:
            kind, payload = record
            outs = self.converter.sample(kind, payload)
        for topic, type_name, msg, t_ns in outs:
            if self._wants(topic):
                self._publish(topic, self._encode[type_name](msg), t_ns)
                self.messages += 1
        self.written += 1

    def _wants(self, topic: str) -> bool:
        return True

    def _publish(self, topic: str, data: bytes, t_ns: int) -> None:
        raise NotImplementedError

    def _write_metadata(self, name: str, values: Mapping[str, str]) -> None:  # noqa: B027 - optional
        """Only files keep metadata."""

    def close(self) -> None:
        self._closed = True


class McapSink(RosSink):
    """A single-file MCAP with the ``ros2`` profile (what rosbag2's mcap storage writes)."""

    name = "mcap"
    # ~150 items a second at 10 Hz (100 of them gyro samples): one wake-up per 0.1 s instead of one per
    # item took the sink thread from 2.5 % to 1.x % of a core (benchmarks/bench_loop.py, 10 Hz)
    batch_period_s = 0.1

    def __init__(self, path: str, plan: TopicPlan, *, chunk_period_s: float | None = 1.0,
                 chunk_size: int = 1 << 20, **kw: Any) -> None:
        super().__init__(plan, **kw)
        import mcap
        import mcap_ros2
        from mcap.writer import CompressionType, Writer

        self.path = path
        try:
            self._fh = open(path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise UsageError(f"cannot write the MCAP file {path}: {exc.strerror or exc}") from None
        self._writer = Writer(self._fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=f"firmware-bridge mcap/{mcap.__version__} "
                                                   f"mcap-ros2-support/{mcap_ros2.__version__}")
        schema_ids = {t: self._writer.register_schema(t, "ros2msg", full_text(t).encode())
                      for t in sorted(set(self.topics.values()))}
        self._channels = {topic: self._writer.register_channel(topic, "cdr", schema_ids[t])
                          for topic, t in self.topics.items()}
        self._seq = dict.fromkeys(self.topics, 0)
        self.chunk_period_s = chunk_period_s
        self._last_chunk = time.monotonic()

    def _publish(self, topic: str, data: bytes, t_ns: int) -> None:
        seq = self._seq[topic] = self._seq[topic] + 1
        self._writer.add_message(self._channels[topic], log_time=t_ns, data=data, publish_time=t_ns, sequence=seq)

    def _write_metadata(self, name: str, values: Mapping[str, str]) -> None:
        self._writer.add_metadata(name, dict(values))

    def flush(self) -> None:
        """Close the chunk in progress and push it to the file, at most once per ``chunk_period_s``
        (a chunk per call would cost the compression and the index its size)."""
        if self._closed or self.chunk_period_s is None:
            return
        now = time.monotonic()
        if now - self._last_chunk >= self.chunk_period_s:
            self._last_chunk = now
            self._writer.flush()

    def close(self) -> None:
        if self._closed:
            return
        super().close()
        try:
            self._writer.finish()
        finally:
            self._fh.close()


class FoxgloveSink(RosSink):
    """The channels served live over the Foxglove WebSocket protocol (``foxglove-sdk``)."""

    name = "foxglove"
    batch_period_s = 0.02  # fewer wake-ups, and a live view 20 ms late at most

    def __init__(self, address: str, plan: TopicPlan, **kw: Any) -> None:
        super().__init__(plan, **kw)
        import foxglove

        host, port = parse_host_port(address, FOXGLOVE_DEFAULT_PORT)
        from firmware_bridge.transport.tcp import local_address_problem

        if problem := local_address_problem(host):  # the SDK's error does not tell this mistake from a busy port
            raise UsageError(f"cannot serve the Foxglove WebSocket on {host}:{port}: {problem}")
        self._context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="firmware-bridge", host=host, port=port, context=self._context)
        except Exception as exc:  # the SDK raises a plain RuntimeError (address in use, bad host)
            raise BridgeError(f"cannot serve the Foxglove WebSocket on {host}:{port}: {exc}") from None
        self.address = (host, self.server.port)
        self._channels = {
            topic: foxglove.Channel(topic, schema=foxglove.Schema(name=t, encoding="ros2msg",
                                                                  data=full_text(t).encode()),
                                    message_encoding="cdr", context=self._context)
            for topic, t in self.topics.items()}
        log.info("Foxglove WebSocket on ws://%s:%d", host, self.server.port)

    def _wants(self, topic: str) -> bool:
        return self._channels[topic].has_sinks()

    def _publish(self, topic: str, data: bytes, t_ns: int) -> None:
        self._channels[topic].log(data, log_time=t_ns)

    def close(self) -> None:
        if self._closed:
            return
        super().close()
        for ch in self._channels.values():
            ch.close()
        self.server.stop()


def metadata_json(value: Any) -> str:
    """A metadata value (MCAP metadata maps strings to strings): compact JSON."""
    return json.dumps(value, default=str, separators=(",", ":"))
