"""The five calibration parameters the IKF learns, and their JSON file.

File layout (schema version 1; every key says its unit)::

    {
      "schema": "firmware-bridge/calibration",
      "schema_version": 1,
      "eps_r": 0.0012,            "eps_r_var": 1.0e-6,          right encoder scale error (1)
      "eps_l": -0.0008,           "eps_l_var": 1.0e-6,          left encoder scale error (1)
      "b_m": 0.004,               "b_var_m2": 4.0e-6,           wheelbase error (m)
      "eps_g": 0.003,             "eps_g_var": 1.0e-6,          gyro scale error (1)
      "bias_g_rad_s": 0.0011,     "bias_g_var_rad2_s2": 1e-8    gyro bias (rad/s)
    }

A measured value is ``(1 + eps) * true``; the wheelbase is ``B_nominal + b_m``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import ConfigError

__all__ = ["Calibration", "SCHEMA", "SCHEMA_VERSION"]

SCHEMA = "firmware-bridge/calibration"
SCHEMA_VERSION = 1

# field name -> JSON key (units in the key names)
_KEYS = {
    "eps_r": "eps_r", "eps_r_var": "eps_r_var",
    "eps_l": "eps_l", "eps_l_var": "eps_l_var",
    "b_m": "b_m", "b_var_m2": "b_var_m2",
    "eps_g": "eps_g", "eps_g_var": "eps_g_var",
    "bias_g_rad_s": "bias_g_rad_s", "bias_g_var_rad2_s2": "bias_g_var_rad2_s2",
}


@dataclass(frozen=True, slots=True)
class Calibration:
    eps_r: float = 0.0
    eps_r_var: float = 0.0
    eps_l: float = 0.0
    eps_l_var: float = 0.0
    b_m: float = 0.0
    b_var_m2: float = 0.0
    eps_g: float = 0.0
    eps_g_var: float = 0.0
    bias_g_rad_s: float = 0.0
    bias_g_var_rad2_s2: float = 0.0

    def __post_init__(self) -> None:
        for name in _KEYS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"Calibration.{name} must be a finite number, got {value!r}")
            if "var" in name and value < 0:
                raise ValueError(f"Calibration.{name} is a variance and must be >= 0, got {value!r}")
        for name in ("eps_r", "eps_l", "eps_g"):
            if getattr(self, name) <= -1.0:
                raise ValueError(f"Calibration.{name} must be > -1 (a scale 1 + eps > 0)")

    @property
    def values(self) -> tuple[float, float, float, float, float]:
        """(eps_r, eps_l, b_m, eps_g, bias_g_rad_s)."""
        return (self.eps_r, self.eps_l, self.b_m, self.eps_g, self.bias_g_rad_s)

    @property
    def variances(self) -> tuple[float, float, float, float, float]:
        return (self.eps_r_var, self.eps_l_var, self.b_var_m2, self.eps_g_var, self.bias_g_var_rad2_s2)

    def to_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION}
        for name, value in asdict(self).items():
            out[_KEYS[name]] = float(value)
        return out

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the JSON file (atomically: a temporary file renamed over the target)."""
        target = Path(path)
        tmp = target.with_name(target.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, target)

    @classmethod
    def from_dict(cls, data: object, *, source: str | None = None) -> Calibration:
        if not isinstance(data, dict):
            raise ConfigError("calibration must be a JSON object", source=source)
        if data.get("schema") != SCHEMA:
            raise ConfigError(f"expected {SCHEMA!r}, got {data.get('schema')!r}", key="schema", source=source)
        version = data.get("schema_version")
        if version != SCHEMA_VERSION:
            raise ConfigError(f"unsupported schema_version {version!r} (this build reads {SCHEMA_VERSION})",
                              key="schema_version", source=source)
        unknown = sorted(set(data) - set(_KEYS.values()) - {"schema", "schema_version"})
        if unknown:
            raise ConfigError(f"unknown keys {unknown}; valid: {sorted(_KEYS.values())}", source=source)
        kwargs: dict[str, float] = {}
        for name, key in _KEYS.items():
            if key not in data:
                raise ConfigError("missing", key=key, source=source)
            value = data[key]
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"must be a number, got {value!r}", key=key, source=source)
            kwargs[name] = float(value)
        try:
            return cls(**kwargs)
        except ValueError as exc:
            raise ConfigError(str(exc), source=source) from exc

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Calibration:
        """Read a file written by :meth:`save`. Malformed content raises ConfigError naming the file."""
        source = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(f"not UTF-8 text ({exc})", source=source) from exc
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
                              source=source) from exc
        return cls.from_dict(data, source=source)
