"""Summarise a capture: what went over each bus, how fast, and what was broken.

``inspect_capture(path)`` returns a plain dict (JSON-ready)::

    {"files": [...], "records": N, "warnings": [...], "decode_errors": K,
     "interfaces": {name: {
         "linktype": 250, "linktype_name": "RTAC_SERIAL",
         "records": n, "bytes": b,                   # bytes on the wire (chunk / message / CAN data)
         "first_ns": t0, "last_ns": t1, "duration_s": d, "rate_hz": n / d (None if d == 0),
         "directions": {"in": ., "out": ., "none": .},
         # per link type, when it applies:
         "p2os": {"out": {"frames": ., "bad_checksum": ., ...}, "in": {...}},   # serial
         "i2c_events": {"nack": ., "timeout": ., ...}, "addresses": ["0x60"],  # I2C
         "can_ids": {"0x120": n}, "can_unknown_ids": {"0x7ff": n},             # CAN
         "event_kinds": {"tick": n},                                           # JSON events
     }}}

P2OS frame counts come from :class:`firmware_bridge.protocols.p2os_framing.P2osFrameDecoder`
(one per direction); when that module is not importable the figure is left out.
"""

from __future__ import annotations

import os
from collections import Counter
from typing import Any

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.reader import read_capture

__all__ = ["format_inspection", "inspect_capture"]


def _known_can_ids() -> set[int] | None:
    try:
        from firmware_bridge.protocols import can_frames
    except ImportError:
        return None
    try:
        return {int(m.frame_id) for m in can_frames.database().messages}
    except Exception:  # a broken DBC must not break inspection; fall back to the named ids
        return {can_frames.GYRO_ADC_ID, can_frames.POSE_XY_ID, can_frames.POSE_THETA_STATUS_ID}


def _p2os_decoder() -> Any | None:
    try:
        from firmware_bridge.protocols.p2os_framing import P2osFrameDecoder
    except ImportError:
        return None
    return P2osFrameDecoder()


def inspect_capture(path: str | os.PathLike[str], *, known_can_ids: set[int] | None = None) -> dict[str, Any]:
    """Per-interface counts, bytes, times, rates and decode problems of a capture (or rotated set)."""
    reader = read_capture(path)
    can_known = known_can_ids if known_can_ids is not None else _known_can_ids()
    ifaces: dict[str, dict[str, Any]] = {}
    decoders: dict[tuple[str, str], Any] = {}
    total = 0
    for rec in reader:
        total += 1
        info = ifaces.get(rec.interface)
        if info is None:
            info = ifaces[rec.interface] = {
                "linktype": rec.linktype,
                "linktype_name": lt.LINKTYPE_NAMES.get(rec.linktype, f"unknown ({rec.linktype})"),
                "records": 0, "bytes": 0, "first_ns": rec.t_ns, "last_ns": rec.t_ns,
                "directions": Counter(), "decode_errors": 0,
            }
        info["records"] += 1
        info["bytes"] += len(rec.data)
        info["first_ns"] = min(info["first_ns"], rec.t_ns)
        info["last_ns"] = max(info["last_ns"], rec.t_ns)
        info["directions"][rec.direction or "none"] += 1
        if rec.error is not None:
            info["decode_errors"] += 1
            continue
        p = rec.payload
        if isinstance(p, lt.SerialChunk):
            key = (rec.interface, rec.direction or "none")
            if key not in decoders:
                decoders[key] = _p2os_decoder()
            if decoders[key] is not None:
                decoders[key].feed(p.data)
        elif isinstance(p, lt.I2cEvent):
            ev = info.setdefault("i2c_events", Counter())
            for name in p.names or [f"0x{p.flags:08x}"]:
                ev[name] += 1
        elif isinstance(p, lt.I2cMessage):
            info.setdefault("addresses", set()).add(p.address)
        elif isinstance(p, lt.SocketCanRecord):
            ident = f"0x{p.arbitration_id:x}"
            info.setdefault("can_ids", Counter())[ident] += 1
            if can_known is not None and p.arbitration_id not in can_known:
                info.setdefault("can_unknown_ids", Counter())[ident] += 1
        elif isinstance(p, dict):
            info.setdefault("event_kinds", Counter())[str(p.get("kind", "?"))] += 1
    for (name, direction), dec in decoders.items():
        if dec is not None:
            ifaces[name].setdefault("p2os", {})[direction] = dict(dec.stats) | {"pending_bytes": dec.buffered}
    for info in ifaces.values():
        duration_s = (info["last_ns"] - info["first_ns"]) / 1e9
        info["duration_s"] = duration_s
        info["rate_hz"] = info["records"] / duration_s if duration_s > 0 else None
        info["directions"] = dict(info["directions"])
        for key in ("i2c_events", "can_ids", "can_unknown_ids", "event_kinds"):
            if key in info:
                info[key] = dict(info[key])
        if "addresses" in info:
            info["addresses"] = [f"0x{a:02x}" for a in sorted(info["addresses"])]
    return {
        "files": [str(p) for p in reader.paths],
        "records": total,
        "interfaces": ifaces,
        "decode_errors": reader.decode_errors,
        "warnings": list(reader.warnings),
    }


def format_inspection(d: dict[str, Any]) -> str:
    """A text table of :func:`inspect_capture`'s result, one line per interface plus problems."""
    lines = [f"files: {', '.join(d['files'])}   records: {d['records']}   decode errors: {d['decode_errors']}"]
    columns = ("interface", "link type", "records", "bytes", "duration s", "rate Hz")
    rows = [(name, f"{i['linktype_name']} {i['linktype']}", str(i["records"]), str(i["bytes"]),
             f"{i['duration_s']:.3f}", f"{i['rate_hz']:.1f}" if i["rate_hz"] is not None else "-")
            for name, i in d["interfaces"].items()]
    widths = [max([len(c)] + [len(r[k]) for r in rows]) for k, c in enumerate(columns)]

    def row(cells: tuple[str, ...]) -> str:  # text columns left-aligned, numbers right-aligned
        return " ".join(c.ljust(w) if k < 2 else c.rjust(w) for k, (c, w) in enumerate(zip(cells, widths)))

    head = row(columns)
    lines += [head, "-" * len(head), *(row(r) for r in rows)]
    for name, i in d["interfaces"].items():
        notes = []
        for direction, st in i.get("p2os", {}).items():
            drops = {k: v for k, v in st.items() if k not in ("frames", "pending_bytes") and v}
            text = ", ".join(f"{k} {v}" for k, v in sorted(drops.items())) or "no drops"
            notes.append(f"P2OS {direction}: {st.get('frames', 0)} frames, {text}")
        if i.get("i2c_events"):
            notes.append("I2C events: " + ", ".join(f"{k} {v}" for k, v in sorted(i["i2c_events"].items())))
        if i.get("addresses"):
            notes.append("I2C addresses: " + " ".join(i["addresses"]))
        if i.get("can_unknown_ids"):
            notes.append("unknown CAN ids: " + ", ".join(f"{k} x{v}" for k, v in sorted(i["can_unknown_ids"].items())))
        if i.get("event_kinds"):
            notes.append("event kinds: " + ", ".join(f"{k} {v}" for k, v in sorted(i["event_kinds"].items())))
        if i.get("decode_errors"):
            notes.append(f"records that did not decode: {i['decode_errors']}")
        for note in notes:
            lines.append(f"  {name}: {note}")
    for w in d["warnings"][:20]:
        lines.append(f"warning: {w}")
    if len(d["warnings"]) > 20:
        lines.append(f"... and {len(d['warnings']) - 20} more warnings")
    return "\n".join(lines)
