"""A capture replayed into the ROS sinks: ``replay FILE.pcapng --mcap`` and ``capture export --mcap``.

The estimates are recomputed through the replay path (the same codecs,
drivers, feeds, bridge and filters), the raw samples come from the replay's
``on_sample`` hook as the drivers decode them. Stamps follow the live run's:
a simulated capture keeps its simulated seconds; a live capture's clock is
mapped to wall time by its ``session`` event (the capture clock's value at
an epoch timestamp), so the file's stamps are those the live run's MCAP had.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

from firmware_bridge.ros.attach import session_block, start_sessions
from firmware_bridge.runtime.sinks import SinkSet

__all__ = ["capture_clock_mapping", "replay_into_sinks"]


def capture_clock_mapping(path: str | os.PathLike[str]) -> tuple[int, dict[str, str]]:
    """(offset from the capture's clock to wall ns, metadata) from the capture's session event."""
    from firmware_bridge.capture.session import first_session

    session = first_session(path)  # (its fields checked there: CaptureError for a damaged one)
    if session is not None and not session.get("simulated"):
        offset = int(session["_t_ns"]) - int(session["clock_ns"])
        return offset, {"source": "capture", "stamp": "the live run's monotonic clock + wall_minus_clock_ns "
                        "(from the capture's session event)", "wall_minus_clock_ns": str(offset)}
    return 0, {"source": "simulated", "stamp": "the run's clock seconds (simulated capture or no session event)",
               "wall_minus_clock_ns": "0"}


def replay_into_sinks(path: str | os.PathLike[str], cfg: Any, sinks: SinkSet, *, modes: list[str] | None = None,
                      on_record: Callable[[dict[str, Any]], None] | None = None, realtime: bool = False,
                      progress: Callable[[int, int], None] | None = None) -> Any:
    """Replay ``path`` with every record emitted to ``sinks`` and the raw samples to its ROS sinks.

    Returns the :class:`~firmware_bridge.capture.replay.ReplayResult`.
    """
    from firmware_bridge.capture.replay import CaptureReplay

    def record(rec: dict[str, Any]) -> None:
        sinks.emit(rec)
        if on_record is not None:
            on_record(rec)

    from firmware_bridge.devices.samples import EncoderSample

    targets: list[Any] = []

    def on_sample(kind: str, sample: Any) -> None:
        for s in targets:
            sinks.submit(s, (kind, sample))

    replay = CaptureReplay(path, cfg, modes=modes, on_record=record, realtime=realtime, progress=progress)
    st = replay.station  # the replay's station: the same listener hooks as a live run's
    st.robot.add_listener(lambda s: on_sample("encoder", s) if isinstance(s, EncoderSample) else None)
    if st.gyro_source is not None:
        st.gyro_source.add_listener(lambda s: on_sample("gyro", s))
    if st.compass_feed is not None:
        st.compass_feed.add_listener(lambda s: on_sample("compass", s))

    def session() -> dict[str, str]:
        prior = st.gyro_bias_prior
        startup = {"gyro_null_v": st.gyro_source.model.null_v if st.gyro_source is not None else None,
                   "gyro_bias_prior": list(prior) if prior is not None else None,
                   "compass_heading_offset_deg": st.compass.heading_offset_deg if st.compass is not None else None}
        return session_block(replay.cfg, startup=startup, source=f"replay of {os.path.basename(str(path))}")

    offset, clock = capture_clock_mapping(path)
    targets.extend(start_sessions(sinks, offset, clock, session))
    return replay.run()
