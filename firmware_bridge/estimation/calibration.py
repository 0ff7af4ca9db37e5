"""The five calibration parameters the IKF learns (and the compass deviation ogcd learns), and their JSON file.

File layout (schema version 2; every key says its unit)::

    {
      "schema": "firmware-bridge/calibration",
      "schema_version": 2,
      "eps_r": 0.0012,            "eps_r_var": 1.0e-6,          right encoder scale error (1)
      "eps_l": -0.0008,           "eps_l_var": 1.0e-6,          left encoder scale error (1)
      "b_m": 0.004,               "b_var_m2": 4.0e-6,           wheelbase error (m)
      "eps_g": 0.003,             "eps_g_var": 1.0e-6,          gyro scale error (1)
      "bias_g_rad_s": 0.0011,     "bias_g_var_rad2_s2": 1e-8,   gyro bias (rad/s)
      "compass_dev_b_rad": 0.021, "compass_dev_b_var_rad2": 4e-6,   compass deviation, optional:
      "compass_dev_c_rad": ...,   "compass_dev_c_var_rad2": ...,    B sin psi + C cos psi
      "compass_dev_d_rad": ...,   "compass_dev_d_var_rad2": ...,    + D sin 2psi + E cos 2psi
      "compass_dev_e_rad": ...,   "compass_dev_e_var_rad2": ...     (psi the magnetic bearing; all eight or none)
    }

A measured value is ``(1 + eps) * true``; the wheelbase is ``B_nominal + b_m``;
the compass reads ``bearing + deviation(bearing)`` (docs/compass-deviation.md).
Version 1 files (the five parameters only, the same keys) are still read; a
file is always written as version 2, with the deviation keys when it has them.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import ConfigError

__all__ = ["Calibration", "SCHEMA", "SCHEMA_VERSION", "READABLE_VERSIONS", "DEVIATION_KEYS"]

SCHEMA = "firmware-bridge/calibration"
SCHEMA_VERSION = 2
#: versions this build reads (1: the five parameters; 2: plus the optional compass deviation)
READABLE_VERSIONS = (1, 2)
#: the deviation coefficients' keys (value, variance), in the order B, C, D, E
DEVIATION_KEYS = tuple((f"compass_dev_{k}_rad", f"compass_dev_{k}_var_rad2") for k in "bcde")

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
    #: compass deviation coefficients B, C, D, E (rad) and their variances (rad^2), or None (not learnt)
    deviation: tuple[float, ...] | None = None
    deviation_var: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if (self.deviation is None) != (self.deviation_var is None):
            raise ValueError("Calibration.deviation and deviation_var go together (both or neither)")
        if self.deviation is not None and self.deviation_var is not None:
            values = tuple(self.deviation) + tuple(self.deviation_var)
            if len(self.deviation) != 4 or len(self.deviation_var) != 4 or not all(
                    isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values):
                raise ValueError("Calibration.deviation needs four finite coefficients and four variances")
            if min(self.deviation_var) < 0:
                raise ValueError("Calibration.deviation_var are variances and must be >= 0")
            object.__setattr__(self, "deviation", tuple(float(v) for v in self.deviation))
            object.__setattr__(self, "deviation_var", tuple(float(v) for v in self.deviation_var))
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
            if name in _KEYS:
                out[_KEYS[name]] = float(value)
        if self.deviation is not None and self.deviation_var is not None:
            for (key, var_key), value, var in zip(DEVIATION_KEYS, self.deviation, self.deviation_var):
                out[key] = value
                out[var_key] = var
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
        if isinstance(version, bool) or version not in READABLE_VERSIONS:
            raise ConfigError(f"unsupported schema_version {version!r} (this build reads "
                              f"{', '.join(map(str, READABLE_VERSIONS))})", key="schema_version", source=source)
        dev_keys = [k for pair in DEVIATION_KEYS for k in pair] if version >= 2 else []
        valid = set(_KEYS.values()) | set(dev_keys)
        unknown = sorted(set(data) - valid - {"schema", "schema_version"})
        if unknown:
            raise ConfigError(f"unknown keys {unknown}; valid: {sorted(valid)}", source=source)
        present = [k for k in dev_keys if k in data]
        if present and len(present) != len(dev_keys):
            missing = sorted(set(dev_keys) - set(present))
            raise ConfigError(f"the compass deviation needs all eight keys; missing {missing}", source=source)
        kwargs: dict[str, float] = {}
        for name, key in _KEYS.items():
            if key not in data:
                raise ConfigError("missing", key=key, source=source)
            kwargs[name] = _number(data[key], key, source)
        dev: dict[str, tuple[float, ...]] = {}
        if present:
            for slot, index in (("deviation", 0), ("deviation_var", 1)):
                values = []
                for pair in DEVIATION_KEYS:
                    values.append(_number(data[pair[index]], pair[index], source))
                dev[slot] = tuple(values)
        try:
            return cls(**kwargs, **dev)  # type: ignore[arg-type]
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
        except OSError as exc:  # missing, a folder, unreadable: the config names a file that is not one
            raise ConfigError(f"cannot read the calibration file: {exc.strerror or exc}", source=source) from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
                              source=source) from exc
        except (ValueError, RecursionError) as exc:  # an integer of thousands of digits, nesting past the stack
            raise ConfigError(f"not a calibration file: {str(exc)[:80]}", source=source) from None
        return cls.from_dict(data, source=source)


def _number(value: object, key: str, source: str) -> float:
    """A calibration value as a float: a JSON number that fits one (ConfigError naming the key otherwise)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"must be a number, got {value!r:.40}", key=key, source=source)
    try:
        return float(value)
    except OverflowError:
        raise ConfigError("is too large for a number", key=key, source=source) from None
