"""The bridge's TOML configuration: schema, defaults, validation.

The schema is the dataclasses below: one per ``[section]``, one field per key,
with its type, default and allowed values. :func:`load_config` reads a file with
the stdlib ``tomllib`` and validates every key: an unknown section or key, a
wrong type or an out-of-range value raises :class:`~firmware_bridge.errors.ConfigError`
naming the key and the file (the CLI exits with code 2). ``firmware-bridge
config example`` prints a complete, commented example (``data/example.toml``),
which is also what runs when no config is given: every device emulated.

Units are in the key names (``period_s``, ``rate_hz``, ``wheelbase_m``).
Transports are URLs (``serial:///dev/ttyS0?baud=9600``, ``tcp://127.0.0.1:8101``,
``i2c:1``, ``can:socketcan:can0``) or ``emu:...`` for the in-process emulators.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from firmware_bridge.errors import ConfigError, with_article
from firmware_bridge.protocols.ads1115 import PGA_FS_V

__all__ = [
    "BridgeConfig", "RobotConfig", "CompassConfig", "GyroConfig", "AccelConfig", "FilterSection", "SchedulerConfig",
    "SinksConfig", "CaptureConfig", "CalibrationConfig", "EmulationConfig", "PassthroughConfig",
    "load_config", "parse_config", "example_config_text", "default_config", "check_transports", "override_section",
    "check_accel_modes", "ACCEL_MODES",
]

FUSION_MODES = ("odometry", "gyro", "og", "ogc", "ogcd", "oga", "ogca")
#: the modes with update C: they need the accelerometer ([accel] enabled)
ACCEL_MODES = ("oga", "ogca")
GYRO_SOURCES = ("i2c-adc", "can-adc", "gyropac")
#: how far a gate's stated probability may be from chi-square(1)'s survival at its threshold (relative)
GATE_PROBABILITY_RTOL = 0.05
ACCEL_ADDRESSES = (0x53, 0x1D)  # ADXL345 with ALT ADDRESS (SDO) low / high
ACCEL_RATES_HZ = (100.0, 200.0)  # what a 100 kHz I2C bus carries (see devices/adxl345.py)
ACCEL_RANGES_G = (2, 4, 8, 16)
ROUTES = ("rectangle", "umbmark-cw", "umbmark-ccw", "figure-eight", "random", "idle")
ROUTES_WITHOUT_LAPS = ("random", "idle")  # runtime/missions.py: their route factories take no laps


def _choice(*values: str):
    def check(v: Any) -> str | None:
        return None if v in values else f"must be one of {', '.join(map(repr, values))}"
    return check


def _range(lo: float | None = None, hi: float | None = None, *, open_lo: bool = False):
    def check(v: Any) -> str | None:
        if not math.isfinite(v):  # TOML has nan and inf; no figure here is either
            return "must be a finite number"
        if lo is not None and (v <= lo if open_lo else v < lo):
            return f"must be {'>' if open_lo else '>='} {lo}"
        if hi is not None and v > hi:
            return f"must be <= {hi}"
        return None
    return check


def _one_of(*values: Any, show=repr):
    def check(v: Any) -> str | None:
        return None if v in values else f"must be one of {', '.join(show(x) for x in values)}"
    return check


def _rotation_bytes(v: int) -> str | None:
    """0 (no rotation) or a file size the capture writer can rotate at (capture/writer.py: its blocks)."""
    return None if v == 0 or v >= 4096 else "must be 0 (no rotation) or at least 4096 bytes"


def _lever_arm(v: list[float]) -> str | None:
    if len(v) not in (2, 3):
        return "must be [x, y] or [x, y, z] in metres (from the wheel-axis centre, body frame)"
    if not all(math.isfinite(x) and abs(x) <= 2.0 for x in v):
        return "must hold finite numbers of at most 2 m"
    return None


def _four_deg(v: list[float]) -> str | None:
    if len(v) != 4 or not all(math.isfinite(x) and abs(x) <= 30.0 for x in v):
        return "must be four finite numbers of degrees (B, C, D, E), each within 30 deg"
    return None


def _four_std_deg(v: list[float]) -> str | None:
    return _four_deg(v) or (None if min(v) > 0 else "sigmas must be > 0")


def _auto_or_range(lo: float, hi: float):
    """"auto", or a number in (lo, hi]."""
    in_range = _range(lo, hi, open_lo=True)

    def check(v: Any) -> str | None:
        if isinstance(v, str):
            return None if v == "auto" else 'must be a number or "auto"'
        problem = in_range(v)
        return None if problem is None else f'{problem} (or "auto")'
    return check


def _opt(check):
    return {"check": check}


@dataclass(frozen=True)
class RobotConfig:
    transport: str = "emu:pioneer"
    # "auto": the model the robot reports at SYNC2 (its subtype); else one of devices.robot_params.MODELS
    model: str = "auto"
    ticks_per_mm: float = field(default=128.0, metadata=_opt(_range(0, open_lo=True)))
    wheelbase_m: float = field(default=0.357, metadata=_opt(_range(0.05, 2.0)))
    # overrides of the model's conversion factors, by name (devices.robot_params.OVERRIDABLE)
    params: dict[str, float] = field(default_factory=dict)
    sync_timeout_s: float = field(default=1.0, metadata=_opt(_range(0.05, 30)))
    link_timeout_s: float = field(default=2.0, metadata=_opt(_range(0.2, 60)))
    pulse_period_s: float = field(default=0.5, metadata=_opt(_range(0.05, 1.9)))
    encoder_stream: bool = True
    # no ENCODER packet this long after the request (or the last one): odometry from the SIPs' pose
    encoder_timeout_s: float = field(default=1.0, metadata=_opt(_range(0.1, 60)))


@dataclass(frozen=True)
class CompassConfig:
    enabled: bool = True
    transport: str = "emu:i2c"
    address: int = field(default=0x60, metadata=_opt(_range(0x03, 0x77)))
    period_s: float = field(default=0.1, metadata=_opt(_range(0.033, 10)))
    stale_after_s: float = field(default=0.5, metadata=_opt(_range(0.05, 60)))
    # degrees; "auto" = captured at start-up so that the start heading is 0
    heading_offset_deg: float | str = field(default="auto")


@dataclass(frozen=True)
class GyroConfig:
    enabled: bool = True
    source: str = field(default="i2c-adc", metadata=_opt(_choice(*GYRO_SOURCES)))
    transport: str = "emu:i2c"
    address: int = field(default=0x48, metadata=_opt(_range(0x03, 0x77)))
    rate_hz: float = field(default=100.0, metadata=_opt(_range(1, 1000)))
    adc_full_scale_v: float = field(default=6.144, metadata=_opt(_one_of(*sorted(set(PGA_FS_V)), show=lambda v: f"{v:g}")))
    null_v: float = field(default=2.5, metadata=_opt(_range(0, 5)))
    scale_v_per_deg_s: float = field(default=0.020, metadata=_opt(_range(0, 1, open_lo=True)))
    supply_v: float = field(default=5.0, metadata=_opt(_range(3, 6)))
    null_calibration_s: float = field(default=2.0, metadata=_opt(_range(0, 60)))
    stale_after_s: float = field(default=0.2, metadata=_opt(_range(0.01, 60)))


@dataclass(frozen=True)
class AccelConfig:
    """ADXL345 accelerometer on I2C: the station reads it when enabled (update C of modes oga, ogca)."""

    enabled: bool = False
    transport: str = "emu:i2c"
    address: int = field(default=0x53, metadata=_opt(_one_of(*ACCEL_ADDRESSES, show=lambda a: f"0x{a:02x}")))
    rate_hz: float = field(default=100.0, metadata=_opt(_one_of(*ACCEL_RATES_HZ, show=lambda r: f"{r:g}")))
    range_g: int = field(default=4, metadata=_opt(_one_of(*ACCEL_RANGES_G)))
    lever_arm_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0], metadata=_opt(_lever_arm))
    stale_after_s: float = field(default=0.5, metadata=_opt(_range(0.02, 60)))

    def __post_init__(self) -> None:
        object.__setattr__(self, "lever_arm_m", [float(v) for v in self.lever_arm_m])


@dataclass(frozen=True)
class FilterSection:
    mode: str = field(default="ogc", metadata=_opt(_choice(*FUSION_MODES)))
    # Gates on the normalized innovation squared (1 dof). 9.0 <-> p = 0.0027 (3 sigma).
    gate_a_chi2: float = field(default=9.0, metadata=_opt(_range(0, open_lo=True)))
    gate_a_probability: float = field(default=0.0027, metadata=_opt(_range(0, 1)))
    gate_b_chi2: float = field(default=9.0, metadata=_opt(_range(0, open_lo=True)))
    gate_b_probability: float = field(default=0.0027, metadata=_opt(_range(0, 1)))
    # update C (modes oga, ogca: encoders against the accelerometer), the same kind of gate
    gate_c_chi2: float = field(default=9.0, metadata=_opt(_range(0, open_lo=True)))
    gate_c_probability: float = field(default=0.0027, metadata=_opt(_range(0, 1)))
    # a channel of update C rejected without a break this long restarts from the encoders (never latches)
    accel_reset_after_s: float = field(default=1.0, metadata=_opt(_range(0, 60, open_lo=True)))
    compass_fail_after_s: float = field(default=10.0, metadata=_opt(_range(0, open_lo=True)))
    compass_recover_consistent_n: int = field(default=5, metadata=_opt(_range(1, 1000)))
    # ogcd: prior of the compass deviation coefficients B, C, D, E and their sigmas, degrees
    # (estimation/deviation.py); a calibration file with learnt coefficients overrides them
    compass_deviation_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0],
                                               metadata=_opt(_four_deg))
    compass_deviation_std_deg: list[float] = field(default_factory=lambda: [1.22, 1.22, 0.5, 0.5],
                                                   metadata=_opt(_four_std_deg))
    # ogcd, ogc: sigma of the compass offset's error (deg). "auto": a captured offset is the mean of the
    # readings at standstill, so its error is the module's white noise over sqrt(their number)
    # (runtime/assembly.py: compass_offset_error_std_deg); a configured offset's, 0.3 (set its accuracy)
    compass_offset_error_std_deg: float | str = field(default="auto", metadata=_opt(_auto_or_range(0, 30)))
    # ogc, ogca: the compass deviation they do not learn, carried as consider states ("consider", with ogcd's prior
    # above) or the nine-state filter's dwell rule ("dwell": tune's batched filter, the last round's ogc)
    unlearnt_deviation: str = field(default="consider", metadata=_opt(_choice("consider", "dwell")))
    # odometry, gyro, og (the nine-state modes without update B or C): the reported pose covariance carries
    # the heading error's second order in the position (estimation/second_order.py); the filter's P, gains
    # and estimates are the same either way
    heading_second_order: bool = True
    # Overrides of estimation.noise.NoiseConfig fields, by name (checked against that dataclass).
    noise: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("compass_deviation_deg", "compass_deviation_std_deg"):
            object.__setattr__(self, name, [float(v) for v in getattr(self, name)])


@dataclass(frozen=True)
class SchedulerConfig:
    rate_hz: float = field(default=10.0, metadata=_opt(_range(0, 100, open_lo=True)))
    fifo_priority: int = field(default=0, metadata=_opt(_range(0, 99)))  # 0 = default scheduling
    lock_memory: bool = False
    cpu_affinity: list[int] = field(default_factory=list)
    switch_interval_s: float = field(default=0.0, metadata=_opt(_range(0, 1)))  # 0 = Python's default


@dataclass(frozen=True)
class SinksConfig:
    jsonl: str = ""  # path, "-" for stdout, "" off
    csv: str = ""
    udp: str = ""  # "127.0.0.1:9870"
    can: str = ""  # "can:virtual:pose", "can:socketcan:can0"
    mcap: str = ""  # "run.mcap": ROS 2 messages in MCAP (the ros extra); "" off
    foxglove: str = ""  # "127.0.0.1:8765": live Foxglove WebSocket (the ros extra); "" off
    queue_size: int = field(default=1024, metadata=_opt(_range(1, 1_000_000)))
    status_period_s: float = field(default=5.0, metadata=_opt(_range(0, 3600)))


@dataclass(frozen=True)
class CaptureConfig:
    file: str = ""  # "run.pcapng"; "" = no capture
    max_bytes: int = field(default=0, metadata=_opt(_rotation_bytes))  # 0 = no rotation
    can_log: str = ""  # also write the CAN side through python-can (".blf", ".asc", ".log")


@dataclass(frozen=True)
class CalibrationConfig:
    file: str = ""  # loaded at start when it exists, saved at shutdown
    save_on_exit: bool = True


@dataclass(frozen=True)
class EmulationConfig:
    route: str = field(default="rectangle", metadata=_opt(_choice(*ROUTES)))
    laps: int = field(default=1, metadata=_opt(_range(1, 10000)))
    seed: int = field(default=1, metadata=_opt(_range(0)))  # numpy seeds are non-negative
    errors: str = field(default="table1", metadata=_opt(_choice("table1", "none", "paper")))
    encoder_packets: bool = True  # false: the emulated controller ignores ENCODER, as AMRISim does
    robot_model: str = "p2dx"  # SYNC2 subtype, CONFIGpac and SIP units of this model
    robot_name: str = "FakeP2"  # the emulated robot's name (SYNC2 reply, CONFIGpac)
    robot_serial: str = "FBEMU001"  # its serial number (CONFIGpac)


@dataclass(frozen=True)
class PassthroughConfig:
    listen: str = ""  # "127.0.0.1:8101": serve P2OS to one application on TCP; "" off
    pty: str = ""  # "LINK": serve it on a new pseudo-terminal, symlinked at LINK ("auto": no link); "" off
    fused_pose: bool = False  # rewrite the SIPs' XPOS/YPOS/THPOS with the fused estimate


@dataclass(frozen=True)
class BridgeConfig:
    robot: RobotConfig = field(default_factory=RobotConfig)
    compass: CompassConfig = field(default_factory=CompassConfig)
    gyro: GyroConfig = field(default_factory=GyroConfig)
    accel: AccelConfig = field(default_factory=AccelConfig)
    filter: FilterSection = field(default_factory=FilterSection)
    scheduler: SchedulerConfig = field(default_factory=SchedulerConfig)
    sinks: SinksConfig = field(default_factory=SinksConfig)
    capture: CaptureConfig = field(default_factory=CaptureConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    emulation: EmulationConfig = field(default_factory=EmulationConfig)
    passthrough: PassthroughConfig = field(default_factory=PassthroughConfig)
    source: str = "<defaults>"

    def replace(self, **sections: Any) -> BridgeConfig:
        return dataclasses.replace(self, **sections)


def _type_ok(value: Any, hint: Any) -> bool:
    origin = typing.get_origin(hint)
    if origin in (types.UnionType, typing.Union):
        return any(_type_ok(value, h) for h in typing.get_args(hint))
    if origin is list:
        (item,) = typing.get_args(hint)
        return isinstance(value, list) and all(_type_ok(v, item) for v in value)
    if origin is dict:
        _k, v_hint = typing.get_args(hint)
        return isinstance(value, dict) and all(isinstance(k, str) and _type_ok(v, v_hint) for k, v in value.items())
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, hint)


def _type_name(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_type_name(h) for h in typing.get_args(hint))
    if origin is list:
        return f"list of {_type_name(typing.get_args(hint)[0])}"
    if origin is dict:
        return "table"
    return {float: "number", int: "integer", str: "string", bool: "boolean"}.get(hint, getattr(hint, "__name__", str(hint)))


def _build_section(cls: type, data: Any, section: str, source: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError("must be a table", key=section, source=source)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        full = f"{section}.{key}"
        if key not in fields:
            raise ConfigError(f"unknown key; valid keys: {', '.join(fields)}", key=full, source=source)
        hint = hints[key]
        if (where := _huge_integer(value)) is not None:  # TOML integers have no bound; float() and isfinite() do
            raise ConfigError("an integer too large for any setting here (at most 2^63)",
                              key=f"{full}{where}", source=source)
        if typing.get_origin(hint) is dict and isinstance(value, dict):  # a table of named values: name the one
            item_hint = typing.get_args(hint)[1]
            for name, item in value.items():
                if not _type_ok(item, item_hint):
                    raise ConfigError(f"must be {with_article(_type_name(item_hint))}, got {item!r}", key=f"{full}.{name}",
                                      source=source)
        if not _type_ok(value, hint):
            raise ConfigError(f"must be {with_article(_type_name(hint))}, got {value!r}", key=full, source=source)
        if hint is float or (typing.get_origin(hint) in (types.UnionType, typing.Union) and isinstance(value, int)
                             and float in typing.get_args(hint) and not isinstance(value, bool)):
            value = float(value)
        check = fields[key].metadata.get("check")
        if check is not None:
            problem = check(value)
            if problem:
                raise ConfigError(f"{problem}, got {value!r}", key=full, source=source)
        kwargs[key] = value
    obj = cls(**kwargs)
    _cross_check(obj, section, source)
    return obj


def _huge_integer(value: Any) -> str | None:
    """Where in ``value`` (a TOML value: number, string, list, table) an integer past int64 is ("" for the
    value itself, ".name" or "[i]" inside it), or None."""
    if isinstance(value, int) and not isinstance(value, bool):
        return "" if not -2**63 <= value < 2**63 else None
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for k, item in items:
        inner = _huge_integer(item)
        if inner is not None:
            return (f".{k}" if isinstance(k, str) else f"[{k}]") + inner
    return None


def _known_model(name: str, key: str, source: str, *, auto: bool) -> None:
    from firmware_bridge.devices.robot_params import MODELS, find_model

    if (auto and name == "auto") or find_model(name) is not None:
        return
    raise ConfigError(f"unknown robot model {name!r}; known: {'auto, ' if auto else ''}{', '.join(sorted(MODELS))}",
                      key=key, source=source)


def _host_port(text: str, key: str, source: str) -> None:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not (port.isascii() and port.isdigit()) or not 0 <= int(port) <= 65535:
        raise ConfigError(f"must be HOST:PORT with a port 0..65535, got {text!r}", key=key, source=source)


def _cross_check(obj: Any, section: str, source: str) -> None:
    if isinstance(obj, RobotConfig):
        from firmware_bridge.devices.robot_params import OVERRIDABLE

        _known_model(obj.model, "robot.model", source, auto=True)
        for k, v in obj.params.items():
            if k not in OVERRIDABLE:
                raise ConfigError(f"unknown robot parameter; valid: {', '.join(OVERRIDABLE)}",
                                  key=f"robot.params.{k}", source=source)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"must be > 0, got {v!r}", key=f"robot.params.{k}", source=source)
    if isinstance(obj, EmulationConfig):
        _known_model(obj.robot_model, "emulation.robot_model", source, auto=False)
        for key in ("robot_name", "robot_serial"):  # P2OS strings (SYNC2 reply, CONFIGpac): Latin-1, NUL-ended
            text = getattr(obj, key)
            if not 1 <= len(text) <= 20 or not text.isprintable() or max(map(ord, text)) > 255:
                raise ConfigError(f"must be 1 to 20 printable Latin-1 characters, got {text!r}",
                                  key=f"emulation.{key}", source=source)
    if isinstance(obj, SinksConfig) and obj.foxglove:
        _host_port(obj.foxglove, "sinks.foxglove", source)
    if isinstance(obj, PassthroughConfig):
        if obj.listen:
            _host_port(obj.listen, "passthrough.listen", source)
        if obj.listen and obj.pty:
            raise ConfigError("listen and pty are exclusive: serve the application on one of them",
                              key="passthrough.pty", source=source)
    if isinstance(obj, CompassConfig):
        offset = obj.heading_offset_deg
        if isinstance(offset, str) and offset != "auto":
            raise ConfigError('must be a number of degrees or "auto"', key="compass.heading_offset_deg", source=source)
        if not isinstance(offset, str) and not math.isfinite(offset):
            raise ConfigError(f'must be a finite number of degrees or "auto", got {offset!r}',
                              key="compass.heading_offset_deg", source=source)
    if isinstance(obj, FilterSection):
        for gate in ("a", "b", "c"):
            threshold, prob = getattr(obj, f"gate_{gate}_chi2"), getattr(obj, f"gate_{gate}_probability")
            survival = math.erfc(math.sqrt(threshold / 2.0))  # P(chi-square(1) > threshold)
            if abs(survival - prob) > GATE_PROBABILITY_RTOL * prob + 1e-9:
                raise ConfigError(f"gate_{gate}_chi2 = {threshold:g} is exceeded with probability {survival:.3g} "
                                  f"(chi-square, 1 dof), not {prob:g}; change one of the two",
                                  key=f"filter.gate_{gate}_probability", source=source)
    if isinstance(obj, EmulationConfig) and obj.laps != 1 and obj.route in ROUTES_WITHOUT_LAPS:
        raise ConfigError(f"route {obj.route!r} has no laps (leave laps at 1)", key="emulation.laps", source=source)
    if isinstance(obj, FilterSection) and obj.noise:
        from firmware_bridge.estimation.noise import NoiseConfig, figure_problem, figures_problem

        valid = {f.name for f in dataclasses.fields(NoiseConfig)}
        for k in obj.noise:
            if k not in valid:
                raise ConfigError(f"unknown noise figure; valid: {', '.join(sorted(valid))}",
                                  key=f"filter.noise.{k}", source=source)
            problem = figure_problem(k, obj.noise[k])
            if problem is not None:
                raise ConfigError(problem, key=f"filter.noise.{k}", source=source)
        problem = figures_problem(obj.noise)  # the figures together (one model of the floor's slip, ...)
        if problem is not None:
            raise ConfigError(problem, key="filter.noise", source=source)


_SECTIONS: dict[str, type] = {f.name: f.default_factory for f in dataclasses.fields(BridgeConfig)  # type: ignore[misc]
                              if f.name != "source"}


def parse_config(data: dict[str, Any], source: str = "<config>") -> BridgeConfig:
    """Validate an already-parsed TOML document."""
    sections: dict[str, Any] = {}
    for name, value in data.items():
        if name not in _SECTIONS:
            raise ConfigError(f"unknown section; valid sections: {', '.join(_SECTIONS)}", key=name, source=source)
        sections[name] = _build_section(_SECTIONS[name], value, name, source)
    cfg = BridgeConfig(**sections, source=source)
    check_accel_modes(cfg, [cfg.filter.mode], key="filter.mode")
    return cfg


def check_accel_modes(cfg: BridgeConfig, modes: list[str], *, key: str) -> None:
    """Modes with update C (oga, ogca) need the accelerometer: ConfigError naming ``key`` when
    ``[accel]`` is not enabled."""
    wanting = [m for m in modes if m in ACCEL_MODES]
    if wanting and not cfg.accel.enabled:
        raise ConfigError(f"mode {wanting[0]} needs the accelerometer: set [accel] enabled = true",
                          key=key, source=cfg.source)


def override_section(cfg: BridgeConfig, section: str, values: dict[str, Any], source: str) -> BridgeConfig:
    """``cfg`` with some keys of one section replaced (command-line options), validated as a file's are."""
    current = dataclasses.asdict(getattr(cfg, section))
    built = _build_section(_SECTIONS[section], {**current, **values}, section, source)
    return cfg.replace(**{section: built})


def load_config(path: str | Path) -> BridgeConfig:
    """Read and validate a TOML config file."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError("file not found", source=str(p)) from None
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror or exc}", source=str(p)) from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text (byte {exc.start})", source=str(p)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", source=str(p)) from None
    except RecursionError:  # tomllib recurses on nested arrays/tables: a hostile file must not crash us
        raise ConfigError("not valid TOML: nested too deeply", source=str(p)) from None
    return parse_config(data, str(p))


def transport_urls(cfg: BridgeConfig) -> list[tuple[str, str, str]]:
    """``(key, url, kind)`` of every transport the config's enabled devices and sinks would open."""
    urls = [("robot.transport", cfg.robot.transport, "stream")]
    if cfg.compass.enabled:
        urls.append(("compass.transport", cfg.compass.transport, "i2c"))
    if cfg.gyro.enabled and cfg.gyro.source != "gyropac":  # the GYROpac comes over the robot's link
        urls.append(("gyro.transport", cfg.gyro.transport, "can" if cfg.gyro.source == "can-adc" else "i2c"))
    if cfg.accel.enabled:
        urls.append(("accel.transport", cfg.accel.transport, "i2c"))
    if cfg.sinks.can:
        urls.append(("sinks.can", cfg.sinks.can, "can"))
    return urls


def check_transports(cfg: BridgeConfig) -> None:
    """Check every transport URL (scheme, options, values) as ``run`` parses it, and the UDP sink's
    address, without opening anything: ConfigError naming the key. Whether a device exists is
    found when ``run`` opens it."""
    from firmware_bridge.errors import UnknownBackend
    from firmware_bridge.transport.check import check_url

    for key, url, kind in transport_urls(cfg):
        try:
            check_url(url, kind)  # type: ignore[arg-type]
        except UnknownBackend as exc:
            raise ConfigError(str(exc), key=key, source=cfg.source) from None
    if cfg.sinks.udp:
        from firmware_bridge.transport.tcp import split_host_port

        try:
            _host, port = split_host_port(cfg.sinks.udp, default_port=9870)
        except ValueError as exc:
            raise ConfigError(f"{exc}; expected HOST:PORT", key="sinks.udp", source=cfg.source) from None
        if port == 0:
            raise ConfigError("port 0 is no destination; give the listener's port (HOST:PORT)", key="sinks.udp",
                              source=cfg.source)


def example_config_text() -> str:
    """The commented example config shipped with the package."""
    return resources.files("firmware_bridge").joinpath("data/example.toml").read_text(encoding="utf-8")


def default_config() -> BridgeConfig:
    """What ``run`` uses without ``--config``: the example, every device emulated."""
    return parse_config(tomllib.loads(example_config_text()), "<built-in example>")
