"""ADS1115 emulator at register level (adc-and-gyro.md 1.1-1.5).

* A write message ``[ptr]`` sets the pointer; ``[ptr, msb, lsb]`` also writes
  the register (Config, Lo_thresh, Hi_thresh; the Conversion register is
  read-only and writes to it are ignored). Pointer bits 7:2 must be 0 per TI;
  **assumption:** they are ignored (masked). A write with a single data byte
  changes nothing (the register needs both bytes).
* A read message returns the pointed register MSB first; bytes past the second
  repeat MSB, LSB (**assumption**; TI says the master stops after the LSB).
* Conversion register: 0 until the first conversion completes, then the last
  completed result. Codes are round-to-nearest (**assumption**, TI leaves it
  open), clipped to 0x7FFF / 0x8000. Inputs are limited to 0..``vdd_v``; an input
  not in ``inputs`` reads 0 V.
* Single-shot (MODE 1): writing OS = 1 while idle starts a conversion; OS reads
  0 until it completes 1/DR later on the clock, then 1. Without a clock it
  completes at once.
* Continuous (MODE 0): conversions run back to back every 1/DR on the clock;
  a config write lets the one in progress finish with the old settings. OS
  reads 0 in continuous mode (**assumption**: a conversion is always in
  progress). Without a clock every Conversion read triggers a fresh conversion.
* The input is sampled at the end of each conversion.
* Lazy continuous conversions (``lazy=None``: whenever every input is a signal
  that says when it changes, i.e. a bound ``voltage`` of an object with
  ``voltage_at(t_s)`` and ``add_change_listener(fn)``, such as the CRS03
  emulator). Instead of one clock event per conversion, the conversions due
  are completed when the registers are next touched or just before the input
  changes, each with the input at its own end instant (``voltage_at``)::

      conversion k ends at  t_k = call_at rounding of t_(k-1) + 1/DR   (same ns as the events)
      completed when        t_k <  now, or
                            t_k == now and the code running now was scheduled
                                   after t_(k-1) (or runs outside any clock callback)

  The second rule is the event order a SimClock gives ties (scheduling order):
  a gyro step or a register read whose timer was scheduled before conversion
  k was started fires before it (at the same instant: by the sequence number
  the conversion reserved when it started; unknown when it started inside a
  later catch-up, then the other code goes first: a triple tie, not met in the rig). ``lazy=False`` keeps the event per conversion.
* General call ``0x06`` (write to address 0x00) resets the registers and powers down.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from emulators.i2c import I2cDevice
from firmware_bridge.protocols import ads1115 as ads

__all__ = ["Ads1115Emulator"]

InputSource = float | Callable[[], float]


class Ads1115Emulator(I2cDevice):
    def __init__(self, inputs: dict[int, InputSource] | None = None, *, clock: Any = None,
                 vdd_v: float = 5.0, lazy: bool | None = None) -> None:
        super().__init__()
        self.inputs: dict[int, InputSource] = dict(inputs or {})
        for channel in self.inputs:
            if channel not in (0, 1, 2, 3):
                raise ValueError(f"input channel must be 0..3 (AIN0..AIN3), got {channel!r}")
        self.clock = clock
        self.vdd_v = vdd_v
        self._lock = threading.RLock()
        self._conversions = 0
        self._timer: Any = None
        self._config_cache: tuple[int, ads.Config] | None = None
        self._inflight_cfg: ads.Config | None = None  # continuous conversion in progress
        # lazy continuous mode: the conversion in flight started at _started_ns, ends at _due_ns
        self._due_ns: int | None = None
        self._started_ns = 0
        self._started_seq: int | None = None
        self._lazy_at: dict[int, Callable[[float], float]] = {}
        capable = clock is not None and bool(self.inputs) and all(
            self._signal_owner(src) is not None for src in self.inputs.values())
        if lazy and not capable:
            raise ValueError("lazy conversions need a clock and inputs that announce their changes "
                             "(a bound voltage() of an object with voltage_at and add_change_listener)")
        self.lazy = capable if lazy is None else bool(lazy)
        if self.lazy:
            for channel, src in self.inputs.items():
                owner = self._signal_owner(src)
                self._lazy_at[channel] = owner.voltage_at
                owner.add_change_listener(self._catch_up)
        self._reset()

    @staticmethod
    def _signal_owner(src: InputSource) -> Any:
        owner = getattr(src, "__self__", None)
        if (getattr(src, "__name__", "") == "voltage" and callable(getattr(owner, "voltage_at", None))
                and callable(getattr(owner, "add_change_listener", None))):
            return owner
        return None

    @property
    def conversions(self) -> int:
        """Conversions completed so far."""
        with self._lock:
            self._catch_up()
            return self._conversions

    # -- state -----------------------------------------------------------------------
    def _reset(self) -> None:
        with self._lock:
            self._catch_up()
            self._due_ns = None
            if self._timer is not None:
                self._timer.cancel()
            self._timer = None
            self._regs = dict(ads.RESET_VALUES)
            self._pointer = ads.PTR_CONVERSION
            self._busy = False  # single-shot conversion in progress

    @property
    def config(self) -> ads.Config:
        raw = self._regs[ads.PTR_CONFIG]
        cached = self._config_cache
        if cached is None or cached[0] != raw:  # decode once per distinct register value
            cached = self._config_cache = (raw, ads.Config.decode(raw))
        return cached[1]

    def register(self, pointer: int) -> int:
        """Raw 16-bit value as a read would return it (for tests)."""
        with self._lock:
            return self._read_register(pointer & 3)

    def close(self) -> None:
        with self._lock:
            self._catch_up()
            self._due_ns = None
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None

    def input_v(self, channel: int | None) -> float:
        if channel is None:
            return 0.0
        source = self.inputs.get(channel, 0.0)
        value = float(source() if callable(source) else source)
        return min(max(value, 0.0), self.vdd_v)

    def _convert(self, cfg: ads.Config) -> None:
        pos, neg = ads.MUX_INPUTS[cfg.mux]
        volts = self.input_v(pos) - (0.0 if neg is None else self.input_v(neg))
        self._regs[ads.PTR_CONVERSION] = ads.volts_to_code(volts, ads.PGA_FS_V[cfg.pga]) & 0xFFFF
        self._conversions += 1

    def _input_at(self, channel: int | None, t_s: float) -> float:
        if channel is None:
            return 0.0
        at = self._lazy_at.get(channel)
        value = float(at(t_s)) if at is not None else float(self.inputs.get(channel, 0.0))  # type: ignore[arg-type]
        return min(max(value, 0.0), self.vdd_v)

    def _catch_up(self) -> None:
        """Lazy mode: complete every conversion that has ended by now (see the module docstring)."""
        due = self._due_ns
        if due is None:
            return
        clock = self.clock
        now_ns = clock.now_ns()
        if due > now_ns:
            return
        with self._lock:
            firing = getattr(clock, "firing_order", None)
            while (due := self._due_ns) is not None and due <= now_ns:
                if due == now_ns and firing is not None and (order := firing()) is not None:
                    # the code running now is an event; it runs first if it was scheduled first
                    if order[0] < self._started_ns or (order[0] == self._started_ns and (
                            self._started_seq is None or order[1] < self._started_seq)):
                        return
                cfg = self._inflight_cfg
                self._due_ns = None
                if cfg is None:
                    return
                if self.config.mode == 0:
                    self._start_lazy(due, chained=True)
                next_due = self._due_ns
                # a conversion that the next one, also ended before now, overwrites in this very
                # loop is never seen: counted, not computed (its input is a pure function of time)
                if next_due is None or next_due >= now_ns:
                    t_s = due / 1e9
                    pos, neg = ads.MUX_INPUTS[cfg.mux]
                    volts = self._input_at(pos, t_s) - (0.0 if neg is None else self._input_at(neg, t_s))
                    self._regs[ads.PTR_CONVERSION] = ads.volts_to_code(volts, ads.PGA_FS_V[cfg.pga]) & 0xFFFF
                self._conversions += 1

    def _start_lazy(self, now_ns: int, *, chained: bool = False) -> None:
        """The next continuous conversion starts at ``now_ns``; it ends where call_at would put it.

        Its place among events due at the same instant (``_started_seq``): started
        by a register write now, the seq its event would get now; chained from a
        conversion that ended at this instant, before the callback running now
        (the event of the ended one fired first) and after an outside caller's
        earlier events; started in the past, unknown (None).
        """
        cfg = self._inflight_cfg = self.config
        self._started_ns = now_ns
        clock = self.clock
        reserve = getattr(clock, "reserve_seq", None)
        order = getattr(clock, "firing_order", lambda: None)()
        if reserve is None or now_ns != clock.now_ns():
            self._started_seq = None
        elif chained and order is not None:
            self._started_seq = order[1]
        else:
            self._started_seq = reserve()
        self._due_ns = max(int(round((now_ns / 1e9 + 1.0 / ads.DATA_RATES_SPS[cfg.dr]) * 1e9)), now_ns)

    # -- timing ------------------------------------------------------------------------
    def _start_single_shot(self, cfg: ads.Config) -> None:
        if self.clock is None:
            self._convert(cfg)
            return
        self._busy = True

        def done() -> None:
            with self._lock:
                self._timer = None
                self._convert(cfg)
                self._busy = False

        self._timer = self.clock.call_at(self.clock.now() + cfg.conversion_time_s, done)

    def _schedule_continuous(self) -> None:
        if self.clock is None or self._timer is not None:
            return
        if self.lazy:
            if self._due_ns is None:
                self._start_lazy(self.clock.now_ns())
            return
        cfg = self._inflight_cfg = self.config  # settings captured at the start of this conversion
        # one clock event per conversion: this is the hot path of a simulation (250-860 SPS)
        self._timer = self.clock.call_at(self.clock.now() + 1.0 / ads.DATA_RATES_SPS[cfg.dr],
                                         self._continuous_done)

    def _continuous_done(self) -> None:
        with self._lock:
            self._timer = None
            cfg = self._inflight_cfg
            if cfg is None:  # reset/close raced with the timer
                return
            self._convert(cfg)
            if self.config.mode == 0:
                self._schedule_continuous()

    # -- registers ----------------------------------------------------------------------
    def _read_register(self, pointer: int) -> int:
        if self._due_ns is not None:
            self._catch_up()
        if pointer == ads.PTR_CONFIG:
            cfg = self._regs[ads.PTR_CONFIG] & 0x7FFF
            idle = not self._busy and not self.config.continuous
            return cfg | (0x8000 if idle else 0)
        if pointer == ads.PTR_CONVERSION and self.clock is None and self.config.continuous:
            self._convert(self.config)
        return self._regs[pointer]

    def _write_register(self, pointer: int, value: int) -> None:
        if self._due_ns is not None:
            self._catch_up()
        if pointer == ads.PTR_CONVERSION:
            return  # read-only
        if pointer != ads.PTR_CONFIG:
            self._regs[pointer] = value
            return
        was_busy = self._busy
        self._regs[ads.PTR_CONFIG] = value & 0x7FFF  # OS is a command bit, not stored
        cfg = ads.Config.decode(value)
        if cfg.continuous:
            self._schedule_continuous()
        elif cfg.os == 1 and not was_busy:
            if self._timer is not None:  # leaving continuous mode: drop the pending conversion
                self._timer.cancel()
                self._timer = None
            self._due_ns = None
            self._start_single_shot(cfg)

    # -- I2C hooks -------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        if not data:
            return
        with self._lock:
            self._pointer = data[0] & 0b11
            if len(data) >= 3:
                self._write_register(self._pointer, (data[1] << 8) | data[2])

    def read(self, n: int) -> bytes:
        with self._lock:
            value = self._read_register(self._pointer)
            pair = value.to_bytes(2, "big")
            return pair if n == 2 else bytes(pair[i % 2] for i in range(n))

    def general_call(self, data: bytes) -> None:
        if data[:1] == bytes([ads.GENERAL_CALL_RESET]):
            self._reset()
