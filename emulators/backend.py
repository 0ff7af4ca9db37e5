"""The ``emu:`` transport scheme (entry point ``firmware_bridge.backends``: ``emu``).

``firmware_bridge.transport.open_stream("emu:pioneer", clock=clock, rig=rig)``
and friends end here. ``rig`` is an :class:`~emulators.rig.EmulatedRig`; without
one, a default rig is made per clock (so the three ``emu:`` devices opened on the
same clock share one world)::

    emu:pioneer   byte stream to the P2OS emulator
    emu:i2c       the EmulatedSMBus with the CMPS03 (0x60) and the ADS1115 (0x48)
    emu:can       a python-can virtual bus on the rig's CAN ADC node channel
"""

from __future__ import annotations

import weakref
from typing import Any

from emulators.rig import EmulatedRig, RigOptions
from firmware_bridge.errors import UnknownBackend
from firmware_bridge.transport.check import kind_name
from firmware_bridge.transport.registry import TransportUrl

__all__ = ["check_url", "open_stream", "open_i2c", "open_can", "build_rig", "rig_for", "RigOptions", "EmulatedRig"]

_RIGS: weakref.WeakKeyDictionary[Any, EmulatedRig] = weakref.WeakKeyDictionary()


def build_rig(clock: Any, options: RigOptions | None = None) -> EmulatedRig:
    """Make a rig on ``clock`` and make it the default for ``emu:`` URLs opened on that clock."""
    rig = EmulatedRig(clock, options)
    _RIGS[clock] = rig
    return rig


def rig_for(clock: Any, rig: EmulatedRig | None = None) -> EmulatedRig:
    if rig is not None:
        return rig
    if clock is None:
        raise UnknownBackend("emu: transports need clock=... (the emulators run on the bridge's clock)")
    existing = _RIGS.get(clock)
    if existing is None or existing.closed:
        existing = build_rig(clock)
    return existing


#: the emulated device of each kind of transport (``emu:pioneer`` is a byte stream, ...)
_DEVICE_OF_KIND = {"stream": "pioneer", "i2c": "i2c", "can": "can"}
_KIND_OF_DEVICE = {device: kind for kind, device in _DEVICE_OF_KIND.items()}


def _check(parsed: TransportUrl, expected: str) -> None:
    if parsed.target != expected:
        what = (f"is {kind_name(_KIND_OF_DEVICE[parsed.target])}, not {kind_name(_KIND_OF_DEVICE[expected])}"
                if parsed.target in _KIND_OF_DEVICE else f"unknown emulated device {parsed.target!r}")
        raise UnknownBackend(f"{what} (use emu:{expected} here)", port=parsed.raw)


def check_url(parsed: TransportUrl, kind: str) -> None:
    """``config check``: the emulated device named by an ``emu:`` URL of this ``kind`` exists."""
    _check(parsed, _DEVICE_OF_KIND[kind])


def open_stream(parsed: TransportUrl, *, clock: Any = None, rig: EmulatedRig | None = None, **_: Any) -> Any:
    _check(parsed, "pioneer")
    return rig_for(clock, rig).open_robot_stream()


def open_i2c(parsed: TransportUrl, *, clock: Any = None, rig: EmulatedRig | None = None, **_: Any) -> Any:
    _check(parsed, "i2c")
    return rig_for(clock, rig).open_i2c()


def open_can(parsed: TransportUrl, *, clock: Any = None, rig: EmulatedRig | None = None, **_: Any) -> Any:
    _check(parsed, "can")
    return rig_for(clock, rig).open_can()


def emulate(device: str, *, tcp: tuple[str, int] | None, pty: str | None, stop_event: Any,
            on_ready: Any, world_seed: int | None = None) -> None:
    """Serve an emulated device in real time until ``stop_event`` (``firmware-bridge emulate``).

    One ground-truth body is shared by every session, so a client that reconnects
    finds the robot where it left it.
    """
    from emulators.serve import pioneer_factory, serve_pty, serve_tcp
    from emulators.world import World, WorldParams
    from firmware_bridge.runtime.clock import RealClock

    if device != "pioneer":
        raise UnknownBackend(f"unknown device {device!r}; valid: pioneer")
    params = WorldParams.paper(world_seed) if world_seed is not None else WorldParams()
    # the world starts now on the clock the sessions run on: a world at t = 0 of the monotonic clock
    # had the first client's first packet integrate the machine's whole uptime (seconds of CPU, 1 ms steps)
    clock = RealClock()
    body = World(params, clock=clock)
    try:
        factory = pioneer_factory(body=body, name="firmware-bridge")
        if tcp is not None:
            serve_tcp(tcp[0], tcp[1], factory, stop_event, on_ready, clock=clock)
        else:
            serve_pty(pty, factory, stop_event, on_ready, clock=clock)
    finally:
        body.close()
        clock.close()
