"""Silicon Sensing CRS03 rate gyro read through an ADC: counts -> volts -> rad/s.

The CRS03-02 is an analog gyro: its output voltage is ratiometric to its 5 V
supply, with the null at Vdd/2 and 20 mV per deg/s, over +/-100 deg/s
(protocols/devices.md section 3, adc-and-gyro.md section 2)::

      output V   0.5 ........ 2.5 ........ 4.5        (Vdd = 5.0 V)
      rate       -100          0          +100 deg/s
      rate_deg_s = sign * (V - null_v) / scale_v_per_deg_s

Conversion chain (one ADC per :class:`AdcSpec`)::

    counts --AdcSpec.counts_to_volts--> volts --Crs03Model--> rate (rad/s, CCW +)

Sign convention: inside the bridge a positive rate is **counter-clockwise**
seen from above (yaw rate about +z, up). ``sign=+1`` means the gyro is mounted
so that its output voltage *rises* for a counter-clockwise turn (sensitive
axis pointing up); a gyro mounted upside down, or wired as Pioneer's GYROpac
accessory (counts below 512 mean CCW, per P2OS-ROS ``ParseGyro``), needs
``sign=-1``.

Ratiometric supply: the null is Vdd/2 and the scale 20 mV/(deg/s) x Vdd/5 V.
An ADC whose reference *is* the gyro supply (``AdcSpec.ratiometric``) measures
the output as a fraction of Vdd, so supply changes cancel; an ADC with its own
reference (the ADS1115) reads absolute volts and needs ``supply_v`` right.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable
from dataclasses import dataclass

__all__ = [
    "AdcSpec",
    "Crs03Model",
    "Crs03Reading",
    "NullCalibration",
    "ADS1115_6V144",
    "ADS1115_4V096",
    "ADC10_5V",
    "ADC12_5V",
]

DEG = math.pi / 180.0


@dataclass(frozen=True)
class AdcSpec:
    """An ADC's transfer function.

    * ``signed``: two's complement codes ``-2**(bits-1) .. 2**(bits-1)-1`` with
      ``lsb_v = full_scale_v / 2**(bits-1)`` (the ADS1115: FSR/2^15, so
      +/-6.144 V gives 187.5 uV per code).
    * unsigned: codes ``0 .. 2**bits-1`` with ``V = counts / (2**bits - 1) *
      full_scale_v`` (the convention of Ryo Watanabe's 10-bit 5 V reader and of
      ARIA's gyro model: ``counts / 1023 * 5``).
    * ``ratiometric``: the ADC's reference is the gyro's own supply, so
      ``full_scale_v`` is replaced by the supply voltage when converting.

    Voltage -> code (emulators) rounds to the nearest code and clips at both ends.
    """

    bits: int
    signed: bool
    full_scale_v: float
    ratiometric: bool = False
    name: str = ""

    def __post_init__(self) -> None:
        if not 2 <= self.bits <= 32:
            raise ValueError(f"ADC bits must be 2..32, got {self.bits}")
        if not self.full_scale_v > 0:
            raise ValueError(f"full_scale_v must be > 0, got {self.full_scale_v}")

    @property
    def min_code(self) -> int:
        return -(1 << (self.bits - 1)) if self.signed else 0

    @property
    def max_code(self) -> int:
        return (1 << (self.bits - 1)) - 1 if self.signed else (1 << self.bits) - 1

    def lsb_v(self, reference_v: float | None = None) -> float:
        """Volts per code (``reference_v`` replaces ``full_scale_v`` when ratiometric)."""
        fs = self._full_scale(reference_v)
        return fs / (1 << (self.bits - 1)) if self.signed else fs / ((1 << self.bits) - 1)

    def _full_scale(self, reference_v: float | None) -> float:
        if self.ratiometric and reference_v is not None:
            return reference_v
        return self.full_scale_v

    def counts_to_volts(self, counts: int, reference_v: float | None = None) -> float:
        return counts * self.lsb_v(reference_v)

    def volts_to_counts(self, volts: float, reference_v: float | None = None) -> int:
        """Nearest code to ``volts``, clipped to the code range (what a converter outputs)."""
        if math.isnan(volts):
            raise ValueError("volts is NaN")
        code = round(volts / self.lsb_v(reference_v))
        return max(self.min_code, min(self.max_code, code))

    def is_clipped(self, counts: int) -> bool:
        """True at either end of the code range, where the input may lie beyond it."""
        return counts <= self.min_code or counts >= self.max_code


#: ADS1115 at PGA +/-6.144 V (single ended use reaches 0x0000..0x7FFF), absolute reference.
ADS1115_6V144 = AdcSpec(16, True, 6.144, name="ADS1115 +/-6.144 V")
#: ADS1115 at PGA +/-4.096 V: clips above 4.096 V, i.e. above +79.8 deg/s on a CRS03-02.
ADS1115_4V096 = AdcSpec(16, True, 4.096, name="ADS1115 +/-4.096 V")
#: 10-bit ADC referenced to the gyro's 5 V (Pioneer GYROpac accessory, Ryo Watanabe's reader).
ADC10_5V = AdcSpec(10, False, 5.0, ratiometric=True, name="10-bit 5 V")
#: 12-bit microcontroller ADC referenced to the gyro's 5 V (e.g. the CAN ADC node).
ADC12_5V = AdcSpec(12, False, 5.0, ratiometric=True, name="12-bit 5 V")


@dataclass(frozen=True, slots=True)
class Crs03Reading:
    """One converted sample: rate (CCW positive), the volts it came from, saturation."""

    rate_rad_s: float
    rate_deg_s: float
    volts: float
    saturated: bool


@dataclass(frozen=True, slots=True)
class NullCalibration:
    """Result of a standstill null calibration; applied to the model only if ``accepted``."""

    accepted: bool
    null_v: float
    std_deg_s: float
    offset_deg_s: float  # measured null minus the configured one, in rate units
    n_samples: int
    reason: str = ""
    #: standard error of the mean (deg/s), from the effective number of independent samples (see calibrate_null)
    stderr_deg_s: float = math.nan


class Crs03Model:
    """The CRS03's transfer function behind one ADC.

    ``null_v`` defaults to ``supply_v / 2`` (datasheet); ``scale_v_per_deg_s`` is
    the datasheet value at 5 V and is scaled by ``supply_v / 5`` (ratiometric).
    A sample is flagged ``saturated`` when the ADC code is at its clip, or the
    rate is within ``saturation_margin_deg_s`` (default: one ADC code) of
    +/-``range_deg_s``, where the gyro's output stops following the rate.

    ``rail_check=True`` also flags a sample at the output *rails*. The gyro's
    output stops at a voltage: the datasheet null (``null_v`` as given, else
    ``supply_v / 2``) plus or minus ``range_deg_s`` times the scale. The check
    above measures the rate from the *calibrated* null; once the standstill
    calibration has moved the null by more than one code (any gyro bias above
    ~0.01 deg/s on the ADS1115), a pinned output converts to a rate just below
    the range and would pass as good (the filter then integrates 100 deg/s the
    robot never turned: the soak's 35-60 deg heading jumps)::

        saturated = clipped code
                    or |rate from null_v|                          >= range_deg_s - margin
                    or (rail_check and |volts - datasheet_null_v| / scale >= range_deg_s - margin)

          volts   0.5 (rail) ..... 2.5 (datasheet null) ..... 4.5 (rail)     CRS03-02 at 5 V
    """

    def __init__(self, adc: AdcSpec, *, null_v: float | None = None, scale_v_per_deg_s: float = 0.020,
                 range_deg_s: float = 100.0, supply_v: float = 5.0, sign: int = +1,
                 saturation_margin_deg_s: float | None = None, rail_check: bool = False) -> None:
        if sign not in (-1, 1):
            raise ValueError(f"sign must be +1 or -1, got {sign!r}")
        if not scale_v_per_deg_s > 0:
            raise ValueError(f"scale_v_per_deg_s must be > 0, got {scale_v_per_deg_s}")
        if not range_deg_s > 0:
            raise ValueError(f"range_deg_s must be > 0, got {range_deg_s}")
        if not supply_v > 0:
            raise ValueError(f"supply_v must be > 0, got {supply_v}")
        self._adc = adc
        self._supply_v = float(supply_v)
        self._cache_adc()
        self.datasheet_null_v = self.supply_v / 2.0 if null_v is None else float(null_v)
        self.null_v = self.datasheet_null_v
        self.scale_v_per_deg_s = float(scale_v_per_deg_s) * self.supply_v / 5.0
        self.range_deg_s = float(range_deg_s)
        self.sign = sign
        if saturation_margin_deg_s is None:
            saturation_margin_deg_s = self.deg_s_per_count
        self.saturation_margin_deg_s = float(saturation_margin_deg_s)
        #: also flag samples whose voltage is within the margin of a rail (see the class docstring)
        self.rail_check = bool(rail_check)

    # -- the ADC constants the hot path uses, recomputed whenever ``adc`` or ``supply_v`` changes ----
    @property
    def adc(self) -> AdcSpec:
        return self._adc

    @adc.setter
    def adc(self, adc: AdcSpec) -> None:
        self._adc = adc
        self._cache_adc()

    @property
    def supply_v(self) -> float:
        return self._supply_v

    @supply_v.setter
    def supply_v(self, supply_v: float) -> None:
        self._supply_v = float(supply_v)
        self._cache_adc()

    def _cache_adc(self) -> None:
        adc = self._adc
        self._lsb_v = adc.lsb_v(self._supply_v)
        self._min_code = adc.min_code
        self._max_code = adc.max_code

    # -- conversions ------------------------------------------------------------
    @property
    def deg_s_per_count(self) -> float:
        """Rate resolution: one ADC code in deg/s."""
        return self.adc.lsb_v(self.supply_v) / self.scale_v_per_deg_s

    def counts_to_volts(self, counts: int) -> float:
        """``adc.counts_to_volts(counts, supply_v)``, on the cached volts per code (the same float)."""
        return counts * self._lsb_v

    def volts_to_rate_deg_s(self, volts: float) -> float:
        return self.sign * (volts - self.null_v) / self.scale_v_per_deg_s

    def rate_deg_s_to_volts(self, rate_deg_s: float) -> float:
        """Inverse of :meth:`volts_to_rate_deg_s` (for tests and emulators)."""
        return self.null_v + self.sign * rate_deg_s * self.scale_v_per_deg_s

    def at_rail(self, volts: float) -> bool:
        """True when ``volts`` is within the saturation margin of an output rail (datasheet null +- range)."""
        return abs(volts - self.datasheet_null_v) / self.scale_v_per_deg_s >= \
            self.range_deg_s - self.saturation_margin_deg_s

    def convert(self, counts: int) -> Crs03Reading:
        """Counts -> :class:`Crs03Reading` (rate CCW positive, saturation flagged)."""
        volts = self.counts_to_volts(counts)
        rate_deg_s = self.volts_to_rate_deg_s(volts)
        saturated = (self.adc.is_clipped(counts)
                     or abs(rate_deg_s) >= self.range_deg_s - self.saturation_margin_deg_s
                     or (self.rail_check and self.at_rail(volts)))
        return Crs03Reading(rate_deg_s * DEG, rate_deg_s, volts, saturated)

    def rate_and_saturation(self, counts: int) -> tuple[float, bool]:
        """``(rate_rad_s, saturated)`` of :meth:`convert`, bit for bit, without building a reading.

        The per-sample path of the gyro sources (100 Hz and more): the same
        arithmetic in the same order, on the ADC constants cached for this
        model (``lsb_v``, the clip codes; recomputed when ``adc`` or ``supply_v``
        is set), reading ``null_v``, the scale and the rail check at every call.
        """
        volts = counts * self._lsb_v
        scale = self.scale_v_per_deg_s
        rate_deg_s = self.sign * (volts - self.null_v) / scale
        limit_deg_s = self.range_deg_s - self.saturation_margin_deg_s
        saturated = (counts <= self._min_code or counts >= self._max_code or abs(rate_deg_s) >= limit_deg_s
                     or (self.rail_check and abs(volts - self.datasheet_null_v) / scale >= limit_deg_s))
        return rate_deg_s * DEG, saturated

    def rate_rad_s(self, counts: int) -> float:
        return self.rate_and_saturation(counts)[0]

    @property
    def null_counts(self) -> float:
        """The null expressed in ADC codes (not rounded)."""
        return self.null_v / self.adc.lsb_v(self.supply_v)

    # -- zero-rate calibration ----------------------------------------------------
    def calibrate_null(self, counts: Iterable[int], *, min_samples: int = 20, max_std_deg_s: float = 0.5,
                       max_offset_deg_s: float = 10.0, apply: bool = True) -> NullCalibration:
        """Estimate the null from samples taken at standstill (mean over N).

        Its standard error is not ``std / sqrt(N)``: the gyro's output low-pass (10 Hz on
        a CRS03) makes neighbouring samples at 100 Hz correlated (lag-1 correlation about
        0.5), so N samples carry the information of fewer. With the lag-1 autocorrelation
        ``rho`` measured from the samples (an AR(1) model, which a first-order low-pass is),
        ``N_eff = N (1 - rho) / (1 + rho)`` and ``stderr = std / sqrt(N_eff)``. Measured on
        the emulated rig (60 seeds, 2 s at standstill): the null's true error was 4.5e-4 rad/s
        RMS while ``std / sqrt(N)`` claimed 2.3e-4 (the filter's gyro-bias prior was
        overconfident by 2x in sigma, and on routes that turn all the time, where update A
        cannot separate the bias from the scale errors, the heading NEES showed it).

        Rejected (and not applied) when there are fewer than ``min_samples``, when
        the spread exceeds ``max_std_deg_s`` (the robot is moving or vibrating),
        when the mean is further than ``max_offset_deg_s`` from the datasheet null
        (a steady turn has a small spread but a large offset), or when any sample
        is at the ADC clip. Accepted results replace :attr:`null_v` if ``apply``.
        """
        values = list(counts)
        n = len(values)
        if n < min_samples:
            return NullCalibration(False, self.null_v, math.nan, math.nan, n,
                                   f"need at least {min_samples} samples, got {n}")
        volts = [self.counts_to_volts(c) for c in values]
        mean_v = statistics.fmean(volts)
        std_deg_s = statistics.pstdev(volts) / self.scale_v_per_deg_s
        offset_deg_s = (mean_v - self.datasheet_null_v) / self.scale_v_per_deg_s
        reason = ""
        if any(self.adc.is_clipped(c) for c in values):
            reason = "samples at the ADC clip"
        elif std_deg_s > max_std_deg_s:
            reason = f"spread {std_deg_s:.3f} deg/s > {max_std_deg_s} deg/s: not at standstill"
        elif abs(offset_deg_s) > max_offset_deg_s:
            reason = (f"null {offset_deg_s:+.2f} deg/s from the datasheet value exceeds "
                      f"{max_offset_deg_s} deg/s: turning or faulty")
        accepted = not reason
        if accepted and apply:
            self.null_v = mean_v
        return NullCalibration(accepted, mean_v, std_deg_s, offset_deg_s, n, reason,
                               std_deg_s / math.sqrt(_effective_samples(volts, mean_v)))

    def __repr__(self) -> str:
        return (f"Crs03Model({self.adc.name or self.adc!r}, null_v={self.null_v:.4f}, "
                f"scale_v_per_deg_s={self.scale_v_per_deg_s}, range_deg_s={self.range_deg_s}, sign={self.sign:+d}"
                f"{', rail_check=True' if self.rail_check else ''})")


def _effective_samples(values: list[float], mean: float) -> float:
    """``N (1 - rho) / (1 + rho)`` with ``rho`` the lag-1 autocorrelation (bias-corrected, clipped to
    [0, 0.95]); at least 1."""
    n = len(values)
    dev = [v - mean for v in values]
    var = sum(d * d for d in dev)
    if n < 2 or var <= 0.0:
        return float(max(n, 1))
    rho = sum(dev[i] * dev[i + 1] for i in range(n - 1)) / var
    rho += (1.0 + 3.0 * rho) / n  # the estimate's small-sample bias (Marriott and Pope, 1954)
    rho = min(max(rho, 0.0), 0.95)
    return max(1.0, n * (1.0 - rho) / (1.0 + rho))
