"""Real-time priority for the tick thread: SCHED_FIFO, mlockall, CPU affinity.

Each is applied only when configured. When the OS refuses (no CAP_SYS_NICE, a
container, a non-Linux host), :func:`apply_realtime` says so once through
``logging`` and carries on with default scheduling: the loop must still run.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

__all__ = ["RealtimePolicy", "apply_realtime"]

_MCL_CURRENT = 1
_MCL_FUTURE = 2


@dataclass(frozen=True)
class RealtimePolicy:
    fifo_priority: int | None = None  # 1..99 for SCHED_FIFO; None = default scheduling
    lock_memory: bool = False
    cpu_affinity: tuple[int, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.fifo_priority is not None and not 1 <= self.fifo_priority <= 99:
            raise ValueError(f"fifo_priority must be 1..99, got {self.fifo_priority}")


def apply_realtime(policy: RealtimePolicy) -> dict[str, str]:
    """Apply ``policy`` to the *calling* thread (and process for mlockall).

    Returns what happened per feature: ``"applied"``, ``"not permitted: ..."``
    or ``"unsupported"``; each refusal is logged once as a warning.
    """
    result: dict[str, str] = {}
    if policy.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(policy.cpu_affinity))
            result["cpu_affinity"] = "applied"
        except (OSError, AttributeError) as exc:
            result["cpu_affinity"] = f"not permitted: {exc}"
    if policy.lock_memory:
        libc_name = ctypes.util.find_library("c")
        try:
            libc = ctypes.CDLL(libc_name, use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
                err = ctypes.get_errno()
                result["lock_memory"] = f"not permitted: {os.strerror(err)}"
            else:
                result["lock_memory"] = "applied"
        except (OSError, AttributeError) as exc:
            result["lock_memory"] = f"unsupported: {exc}"
    if policy.fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(policy.fifo_priority))
            result["sched_fifo"] = "applied"
        except (OSError, AttributeError) as exc:
            result["sched_fifo"] = f"not permitted: {exc}"
    for feature, outcome in result.items():
        if outcome != "applied":
            log.warning("real-time %s %s; continuing with default scheduling", feature, outcome)
    return result
