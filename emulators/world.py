"""The ground-truth world: the true robot body with its error model and the truth record.

``World`` *is* the body that the Pioneer emulator's motor controller drives
(``set_wheel_speeds``, ``step_to(now)`` every ~10 ms). It adds to the ideal
:class:`~emulators.body.DiffDriveBody`:

* systematic errors (:class:`SystematicErrors`): the true encoder scales
  ``1 + eps_i``, the true wheelbase ``B_nominal + b``, and the gyro and compass
  error parameters that the sensor emulators apply;
* non-systematic errors (:class:`NonSystematicErrors`): wheel slip whose
  variance grows with the distance each wheel rolls, slip episodes (patches where
  the wheels lose a fraction of their rotation, a Poisson process in distance;
  the ``slippery`` floor), and bumps (heading and sideways position kicks)
  arriving as a Poisson process in distance and/or time, drawn from seeded RNGs,
  so a run is deterministic given the seed and the same sequence of calls;
* the truth record ``(t, x, y, theta, v, omega)`` every ``truth_record_period_s``
  into a fixed-size ring buffer (memory-flat for 24 h runs) and optionally
  streamed to a callback.

Conventions::

    map frame:   x, y in metres; theta counter-clockwise from +x, radians, unwrapped
    slip:        ground_i = rotation_i + N(0, slip_var_m2_per_m * |rotation_i|)   per wheel
    episode:     ground_i = (1 - f_i) * rotation_i   while an episode lasts (f_i its loss fraction)
    gyro:        rate_meas = (1 + gyro_scale_error) * true_rate + gyro_bias_rad_s  (+ the emulator's noise)
    compass:     true_bearing_deg = wrap_360(bearing_at_theta0_deg - degrees(theta))
                 (clockwise from magnetic north; default 0: the map +x axis faces
                 magnetic north, +y faces west = bearing 270)
                 bearing_meas = wrap_360(true + compass_error_deg(true)), where
                 compass_error_deg(b) = offset + amp * sin(radians(b + phase))

The driver's ``theta_C = wrap(theta_offset - bearing)`` recovers ``theta`` with
``theta_offset = radians(bearing_at_theta0_deg)``.

Table 1 of the seed paper (ranges of the systematic errors, printed as ratios
``1 + eps``) bounds :meth:`SystematicErrors.draw`. The paper gives nothing for
the compass; offsets within +-3 deg and a one-cycle deviation of up to 3 deg
amplitude are this module's assumption (a calibrated CMPS03 indoors).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from emulators.body import DiffDriveBody
from firmware_bridge.angles import wrap_360
from firmware_bridge.runtime.clock import Clock, TimerHandle

__all__ = [
    "TABLE1_RANGES",
    "TABLE1_PAPER_KEYS",
    "PAPER_ERRORS",
    "PAPER_OUTSIDE_TABLE1",
    "SystematicErrors",
    "NonSystematicErrors",
    "GyroErrorParams",
    "WorldParams",
    "FLOORS",
    "TruthSample",
    "TruthRecord",
    "World",
]

# Table 1 of the paper as ikf-model.md reads it, as (low, high) of the *error*
# (the printed ratios minus 1 for the scales), plus this module's compass assumption.
TABLE1_RANGES: dict[str, tuple[float, float]] = {
    "eps_left": (0.9962 - 1.0, 1.0004 - 1.0),
    "eps_right": (0.9947 - 1.0, 1.0010 - 1.0),
    "wheelbase_error_m": (0.0, 0.009),
    "gyro_scale_error": (0.0, 0.0078),
    "gyro_bias_rad_s": (-0.0004, 0.0038),
    "compass_offset_deg": (-3.0, 3.0),  # assumption, not in the paper
    "compass_deviation_amp_deg": (0.0, 3.0),  # assumption, not in the paper
    "compass_deviation_phase_deg": (0.0, 360.0),  # assumption, not in the paper
}
#: the five of Table 1's parameters (in TABLE1_RANGES order) whose 2^5 = 32 corners ``SystematicErrors.corner`` takes
TABLE1_PAPER_KEYS = ("eps_left", "eps_right", "wheelbase_error_m", "gyro_scale_error", "gyro_bias_rad_s")

#: The paper's own robot: the values its experiment implies (docs/paper-experiment.md). The three of the
#: odometry side and the bias are inside Table 1: a least-squares fit of all five to the four figures it
#: reports, its final error (estimate - truth) of odometry (24.4, -36.1) cm and of og (8.7, -12.4) cm, in
#: x and y: full-stack runs of the rectangle, the mean over seeds 1-3 at every point (common random
#: numbers), a grid over Table 1's box (3 x 3 x 4 x 4 x 2) and a bounded least-squares refinement
#: (benchmarks/paper_robot_fit.py). The optimum is a corner of the box: left scale at its low end, right
#: scale, wheelbase error and gyro scale at their high ends, which puts odometry at (23.8, -35.8) cm and og
#: at (4.7, -7.7) cm (residual 6.2 cm, all of it og's). The bias is not identifiable (the standstill null
#: calibration removes it before the run: the fit moves by 0.04 cm over its range), so it is the middle of
#: its range. The gyro scale error is then fitted alone, above Table 1's top (``--gyro-scale``): the paper
#: gives Table 1 as the detail of its Figs. 11 and 12, the filter's *estimates* over the run, and an
#: estimate is no bound on the truth (ours after one lap: og 0.0019, ogc 0.0039 of a true 0.0078); no
#: CRS03 source gives a scale tolerance; odometry does not depend on it. og's final position puts it at
#: 0.0129 (residual 1.3 cm, og (7.6, -12.8) cm), taken as 0.013.
PAPER_ERRORS: dict[str, float] = {
    "eps_left": TABLE1_RANGES["eps_left"][0],  # -0.0038
    "eps_right": TABLE1_RANGES["eps_right"][1],  # +0.0010
    "wheelbase_error_m": TABLE1_RANGES["wheelbase_error_m"][1],  # 9 mm
    "gyro_scale_error": 0.013,  # above Table 1's +0.0078: fitted to og's final position (see above)
    "gyro_bias_rad_s": 0.5 * sum(TABLE1_RANGES["gyro_bias_rad_s"]),  # 0.0017 rad/s
}
#: the one of PAPER_ERRORS outside Table 1's box (above its top), and why: see the comment above
PAPER_OUTSIDE_TABLE1 = ("gyro_scale_error",)


@dataclass(frozen=True, slots=True)
class GyroErrorParams:
    """What the gyro emulator applies: ``rate_meas = scale * true_rate + bias_rad_s``."""

    scale: float
    bias_rad_s: float


@dataclass(frozen=True, slots=True)
class SystematicErrors:
    """The true, constant errors of one robot (see the module docstring for the models)."""

    eps_left: float = 0.0
    eps_right: float = 0.0
    wheelbase_error_m: float = 0.0
    gyro_scale_error: float = 0.0
    gyro_bias_rad_s: float = 0.0
    compass_offset_deg: float = 0.0
    compass_deviation_amp_deg: float = 0.0
    compass_deviation_phase_deg: float = 0.0
    # two-cycle (soft-iron) deviation: not drawn from Table 1 (0 unless set), see the module docstring
    compass_deviation2_amp_deg: float = 0.0
    compass_deviation2_phase_deg: float = 0.0

    @classmethod
    def none(cls) -> SystematicErrors:
        """An ideal robot."""
        return cls()

    @classmethod
    def paper(cls, rng: np.random.Generator) -> SystematicErrors:
        """The paper's robot (:data:`PAPER_ERRORS`); the compass's errors drawn as :meth:`draw` draws them."""
        from dataclasses import replace

        return replace(cls.draw(rng), **PAPER_ERRORS)

    @classmethod
    def corner(cls, index: int, rng: np.random.Generator) -> SystematicErrors:
        """Corner ``index`` (0..31) of Table 1's box: bit k of ``index`` puts parameter k of
        :data:`TABLE1_PAPER_KEYS` at its high end (else its low end); the compass's errors drawn as :meth:`draw` draws them."""
        from dataclasses import replace

        if not (isinstance(index, int) and 0 <= index < 2 ** len(TABLE1_PAPER_KEYS)):
            raise ValueError(f"corner index must be 0..{2 ** len(TABLE1_PAPER_KEYS) - 1}, got {index!r}")
        values = {key: TABLE1_RANGES[key][(index >> k) & 1] for k, key in enumerate(TABLE1_PAPER_KEYS)}
        return replace(cls.draw(rng), **values)

    @classmethod
    def draw(cls, rng: np.random.Generator) -> SystematicErrors:
        """Draw every error uniformly inside :data:`TABLE1_RANGES` (in its order; the two-cycle deviation is 0)."""
        values = {name: float(rng.uniform(low, high)) for name, (low, high) in TABLE1_RANGES.items()}
        return cls(**values)

    def compass_error_deg(self, true_bearing_deg: float) -> float:
        """Offset plus one-cycle (and two-cycle) deviation, in degrees, to add to the true bearing."""
        out = self.compass_offset_deg + self.compass_deviation_amp_deg * math.sin(
            math.radians(true_bearing_deg + self.compass_deviation_phase_deg))
        if self.compass_deviation2_amp_deg:
            out += self.compass_deviation2_amp_deg * math.sin(
                math.radians(2.0 * true_bearing_deg + self.compass_deviation2_phase_deg))
        return out

    def gyro_error_params(self) -> GyroErrorParams:
        return GyroErrorParams(1.0 + self.gyro_scale_error, self.gyro_bias_rad_s)


@dataclass(frozen=True, slots=True)
class NonSystematicErrors:
    """Random errors: wheel slip and bumps. All zero by default (an ideal floor).

    ``slip_var_m2_per_m`` is the *variance* (m^2) of each wheel's slip per metre
    the wheel rolls. Bumps arrive at ``bump_rate_per_m`` per metre of wheel travel
    (mean of both wheels' |rotation|) plus ``bump_rate_per_s`` per second (moving
    or not); each kicks the heading by N(0, bump_heading_sigma_rad^2) and shoves
    the robot sideways by N(0, bump_position_sigma_m^2), spread evenly over
    ``bump_duration_s`` (0 = instantaneous) so that a gyro sampling the true
    rate sees it. Encoders never see a bump.

    Slip episodes start at ``slip_episode_rate_per_m`` per metre of wheel travel
    (counted between episodes) and last ``slip_episode_length_m`` of it; during
    one, each wheel's ground travel is ``1 - f_i`` times its rotation (the
    encoders count the rotation): ``f = clip(N(slip_episode_loss_mean,
    slip_episode_loss_sigma^2), 0, 0.9)`` common to both wheels, the left and
    right wheels ``f -/+ d/2`` with ``d ~ N(0, slip_episode_diff_sigma^2)``,
    drawn once per episode. The common part moves the robot less than the
    encoders say (seen by no sensor but an accelerometer); the differential
    part turns it (seen by the gyro).
    """

    slip_var_m2_per_m: float = 0.0
    bump_rate_per_m: float = 0.0
    bump_rate_per_s: float = 0.0
    bump_heading_sigma_rad: float = 0.0
    bump_position_sigma_m: float = 0.0
    bump_duration_s: float = 0.1
    slip_episode_rate_per_m: float = 0.0
    slip_episode_length_m: float = 0.3
    slip_episode_loss_mean: float = 0.0
    slip_episode_loss_sigma: float = 0.0
    slip_episode_diff_sigma: float = 0.0

    def __post_init__(self) -> None:
        for name in ("slip_var_m2_per_m", "bump_rate_per_m", "bump_rate_per_s",
                     "bump_heading_sigma_rad", "bump_position_sigma_m", "bump_duration_s",
                     "slip_episode_rate_per_m", "slip_episode_length_m", "slip_episode_loss_mean",
                     "slip_episode_loss_sigma", "slip_episode_diff_sigma"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if self.slip_episode_rate_per_m > 0.0 and not self.slip_episode_length_m > 0.0:
            raise ValueError("slip_episode_length_m must be > 0 when slip episodes are on")

    @classmethod
    def typical(cls) -> NonSystematicErrors:
        """An indoor floor (assumption): 1 mm/sqrt(m) slip per wheel, a bump every 50 m."""
        return cls(slip_var_m2_per_m=1e-6, bump_rate_per_m=0.02, bump_heading_sigma_rad=math.radians(0.5),
                   bump_position_sigma_m=0.005)

    @classmethod
    def slippery(cls) -> NonSystematicErrors:
        """A slippery floor (assumption; ``simulate --floor slippery``): the typical floor's white slip,
        plus a slip episode every 5 m of travel on average (0.2 per m, counted between episodes), each
        over 0.25 m of wheel rotation, the wheels losing 5 % (sigma 2.5 %) of it in common and 2 %
        (sigma) between them: about 12 mm of forward travel the encoders count and the robot does not
        make, and a heading kick of about 0.8 deg, per episode; and bumps five times as often (one per
        10 m) and twice as strong (1 deg, 10 mm sigma)."""
        return cls(slip_var_m2_per_m=1e-6, bump_rate_per_m=0.1, bump_heading_sigma_rad=math.radians(1.0),
                   bump_position_sigma_m=0.01, slip_episode_rate_per_m=0.2, slip_episode_length_m=0.25,
                   slip_episode_loss_mean=0.05, slip_episode_loss_sigma=0.025, slip_episode_diff_sigma=0.02)

    def slip_fraction_figures(self) -> tuple[float, float]:
        """The slip episodes' common loss as the filter's slip state models it (docs/update-c.md, "Slip as a
        state"): a zero-mean Gauss-Markov process in wheel travel with the same second moment and the same
        low-frequency spectrum. Its std is ``sqrt(p_on E[f^2])``, ``p_on`` the share of the travel inside an
        episode (its length over length plus mean gap), ``E[f^2] = mean^2 + sigma^2``; its correlation length
        is half an episode's length, the integral of the triangular autocorrelation of a loss held for one
        episode (so that the variance of the summed loss over a distance D, ``2 std^2 L D``, is the episodes'
        ``D / (length + gap) * length^2 E[f^2]``). (0, 0) without episodes."""
        if self.slip_episode_rate_per_m <= 0.0:
            return 0.0, 0.0
        length = self.slip_episode_length_m
        p_on = length / (length + 1.0 / self.slip_episode_rate_per_m)
        return (math.sqrt(p_on * (self.slip_episode_loss_mean ** 2 + self.slip_episode_loss_sigma ** 2)),
                0.5 * length)


#: the floors ``simulate --floor`` offers: name -> its NonSystematicErrors ("default" is today's floor)
FLOORS: dict[str, Callable[[], NonSystematicErrors]] = {"default": NonSystematicErrors.typical,
                                                          "slippery": NonSystematicErrors.slippery}


@dataclass(frozen=True, slots=True)
class WorldParams:
    """Everything that defines one simulated robot and floor."""

    nominal_wheelbase_m: float = 0.357
    ticks_per_m: float = 128_000.0  # 128 ticks/mm: an assumption shared with the driver default
    systematic: SystematicErrors = field(default_factory=SystematicErrors.none)
    nonsystematic: NonSystematicErrors = field(default_factory=NonSystematicErrors)
    seed: int = 0
    truth_record_period_s: float = 0.05
    bearing_at_theta0_deg: float = 0.0

    def __post_init__(self) -> None:
        if not self.nominal_wheelbase_m > 0:
            raise ValueError(f"nominal_wheelbase_m must be > 0, got {self.nominal_wheelbase_m!r}")
        if self.nominal_wheelbase_m + self.systematic.wheelbase_error_m <= 0:
            raise ValueError("the true wheelbase (nominal + error) must be > 0")
        if not self.ticks_per_m > 0:
            raise ValueError(f"ticks_per_m must be > 0, got {self.ticks_per_m!r}")
        if not self.truth_record_period_s > 0:
            raise ValueError(f"truth_record_period_s must be > 0, got {self.truth_record_period_s!r}")

    @classmethod
    def paper(cls, seed: int = 0, *, errors: str = "table1", **overrides: object) -> WorldParams:
        """Systematic errors from ``seed``, typical slip and bumps: ``errors`` "table1" draws them inside
        Table 1, "paper" takes the paper's robot (:data:`PAPER_ERRORS`), "table1-corner-K" corner K."""
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0,)))
        if errors == "table1":
            systematic = SystematicErrors.draw(rng)
        elif errors == "paper":
            systematic = SystematicErrors.paper(rng)
        elif errors.startswith("table1-corner-") and errors[len("table1-corner-"):].isdigit():
            systematic = SystematicErrors.corner(int(errors[len("table1-corner-"):]), rng)
        else:
            raise ValueError(f"errors must be 'table1', 'paper' or 'table1-corner-K', got {errors!r}")
        values: dict[str, object] = {"systematic": systematic,
                                     "nonsystematic": NonSystematicErrors.typical(), "seed": seed}
        values.update(overrides)
        return cls(**values)  # type: ignore[arg-type]

    @property
    def true_wheelbase_m(self) -> float:
        return self.nominal_wheelbase_m + self.systematic.wheelbase_error_m


@dataclass(frozen=True, slots=True)
class TruthSample:
    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float


class TruthRecord:
    """A fixed-capacity ring buffer of truth rows ``(t_s, x_m, y_m, theta_rad, v_m_s, omega_rad_s)``.

    Memory is allocated once; when full, the oldest rows are overwritten and
    counted in ``dropped``.
    """

    COLUMNS = ("t_s", "x_m", "y_m", "theta_rad", "v_m_s", "omega_rad_s")

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._rows = np.zeros((capacity, len(self.COLUMNS)), dtype=np.float64)
        self.capacity = capacity
        self.total = 0  # rows ever appended

    def append(self, sample: TruthSample) -> None:
        self._rows[self.total % self.capacity] = (sample.t_s, sample.x_m, sample.y_m, sample.theta_rad,
                                                  sample.v_m_s, sample.omega_rad_s)
        self.total += 1

    def __len__(self) -> int:
        return min(self.total, self.capacity)

    @property
    def dropped(self) -> int:
        return self.total - len(self)

    def as_array(self) -> np.ndarray:
        """The kept rows, oldest first (a copy), shape ``(len, 6)``."""
        if self.total <= self.capacity:
            return self._rows[: self.total].copy()
        start = self.total % self.capacity
        return np.concatenate((self._rows[start:], self._rows[:start]))

    def column(self, name: str) -> np.ndarray:
        if name not in self.COLUMNS:
            raise ValueError(f"unknown column {name!r}; valid: {', '.join(self.COLUMNS)}")
        return self.as_array()[:, self.COLUMNS.index(name)]

    def latest(self) -> TruthSample | None:
        if self.total == 0:
            return None
        return TruthSample(*(float(v) for v in self._rows[(self.total - 1) % self.capacity]))


@dataclass(slots=True)
class _Bump:
    start_s: float
    duration_s: float
    heading_rad: float
    lateral_m: float


class _NormalStream:
    """Standard normals drawn in blocks from a seeded generator (fast, deterministic)."""

    def __init__(self, rng: np.random.Generator, block: int = 1024) -> None:
        self._rng = rng
        self._block = block
        self._buf = rng.standard_normal(block)
        self._i = 0

    def __call__(self) -> float:
        if self._i >= self._block:
            self._buf = self._rng.standard_normal(self._block)
            self._i = 0
        value = self._buf[self._i]
        self._i += 1
        return float(value)


class World(DiffDriveBody):
    """The true robot on the floor. See the module docstring.

    With a ``clock``, the world steps itself to ``clock.now()`` before every
    truth query and before a wheel-speed change (wheel speeds are constant
    between changes, so lazy stepping is exact), and a periodic timer keeps the
    truth record going while nobody else steps it; call :meth:`close` to cancel
    that timer. Without a clock the caller steps it with :meth:`step_to`.

    ``true_yaw_rate_rad_s()`` is the instantaneous rate (wheel speeds over the
    true wheelbase plus any bump in progress); slip is white in distance, so it
    has no rate: an emulator that needs the exact heading increment between two
    samples should difference :meth:`true_heading_rad` instead.

    Stepping, commands and truth queries hold one re-entrant lock, so on a
    RealClock a query from another thread never sees a half-done step.

    ``sync_period_s`` is the period of that timer (default: the truth record
    period); a real-time rig, whose motor controller steps the world every
    20 ms anyway, sets it long to save wake-ups: the record rows are the same
    (:meth:`step_to` records at every record instant it crosses).
    ``heading_history`` > 0 keeps that many ``(t_s, theta_rad)`` step ends, so
    :meth:`heading_at` can answer for an instant in the recent past (a lazily
    stepped gyro emulator asks for its step instants after the fact).
    """

    def __init__(self, params: WorldParams | None = None, *, clock: Clock | None = None,
                 on_truth: Callable[[TruthSample], None] | None = None,
                 record_capacity: int = 72_000, sync_period_s: float | None = None,
                 heading_history: int = 0) -> None:
        if sync_period_s is not None and not sync_period_s > 0:
            raise ValueError(f"sync_period_s must be > 0, got {sync_period_s!r}")
        if heading_history < 0:
            raise ValueError(f"heading_history must be >= 0, got {heading_history!r}")
        self._lock = threading.RLock()
        self.params = params if params is not None else WorldParams()
        sys_err = self.params.systematic
        t0_s = clock.now() if clock is not None else 0.0
        super().__init__(wheelbase_m=self.params.true_wheelbase_m, ticks_per_m=self.params.ticks_per_m,
                         encoder_scale_left=1.0 + sys_err.eps_left, encoder_scale_right=1.0 + sys_err.eps_right,
                         t0_s=t0_s)
        self.clock = clock
        self.on_truth = on_truth
        self.truth = TruthRecord(record_capacity)
        self.bumps_applied = 0
        ns = self.params.nonsystematic
        self._slip_sigma_per_sqrt_m = math.sqrt(ns.slip_var_m2_per_m)
        self._slip_normal = _NormalStream(np.random.default_rng(np.random.SeedSequence(self.params.seed,
                                                                                       spawn_key=(1,))))
        self._bump_rng = np.random.default_rng(np.random.SeedSequence(self.params.seed, spawn_key=(2,)))
        self._m_to_bump = self._draw_gap(ns.bump_rate_per_m)
        self._s_to_bump = self._draw_gap(ns.bump_rate_per_s)
        self._bumps: list[_Bump] = []
        self.slip_episodes = 0  # slip episodes started
        self._episode_rate_per_m = ns.slip_episode_rate_per_m
        self._episode_left_m = 0.0  # wheel travel left in the episode in progress
        self._episode_loss = (0.0, 0.0)  # its loss fractions (left, right)
        if self._episode_rate_per_m > 0.0:  # its own stream: the other draws stay as they were without episodes
            self._episode_rng = np.random.default_rng(np.random.SeedSequence(self.params.seed, spawn_key=(3,)))
            self._m_to_episode = float(self._episode_rng.exponential(1.0 / self._episode_rate_per_m))
        self._t0_s = t0_s
        self._record_k = 0
        self._record()  # the initial state at t0
        self._heading_history: deque[tuple[float, float]] | None = (
            deque([(t0_s, self.theta_rad)], maxlen=heading_history) if heading_history else None)
        self._timer: TimerHandle | None = None
        if clock is not None:
            period_s = self.params.truth_record_period_s if sync_period_s is None else sync_period_s
            self._timer = clock.call_every(period_s, self.sync)

    # -- lifecycle ------------------------------------------------------------------
    def close(self) -> None:
        """Cancel the record timer (idempotent)."""
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def sync(self) -> None:
        """Step to the clock's now (no-op without a clock)."""
        clock = self.clock
        if clock is not None:
            now = clock.now()
            if now > self.t_s:  # step_to would do nothing otherwise (checked here: a hot path)
                self.step_to(now)

    # -- commands -------------------------------------------------------------------
    def set_wheel_speeds(self, left_m_s: float, right_m_s: float) -> None:
        with self._lock:
            self.sync()
            super().set_wheel_speeds(left_m_s, right_m_s)

    def bump(self, heading_kick_rad: float = 0.0, position_kick_m: float = 0.0, *,
             duration_s: float | None = None) -> None:
        """Inject one bump now: heading kick (CCW +) and sideways shove (to the robot's left +)."""
        dur = self.params.nonsystematic.bump_duration_s if duration_s is None else duration_s
        if dur < 0:
            raise ValueError(f"duration_s must be >= 0, got {dur}")
        with self._lock:
            self.sync()
            self._start_bump(_Bump(self.t_s, dur, float(heading_kick_rad), float(position_kick_m)))
            if self._heading_history is not None:
                self._heading_history.append((self.t_s, self.theta_rad))

    # -- stepping -------------------------------------------------------------------
    def step_to(self, t_s: float) -> None:
        """Integrate up to ``t_s`` (never backwards), recording truth at each record instant crossed."""
        period = self.params.truth_record_period_s
        with self._lock:
            while t_s > self.t_s:
                next_record_s = self._t0_s + (self._record_k + 1) * period
                t_end = min(t_s, next_record_s)
                self._advance(t_end)
                if self._heading_history is not None:
                    self._heading_history.append((t_end, self.theta_rad))
                if t_end == next_record_s:
                    self._record_k += 1
                    self._record()

    def move_wheels(self, d_left_m: float, d_right_m: float,
                    slip_left_m: float = 0.0, slip_right_m: float = 0.0) -> None:
        """Roll the wheels by ``d_*``; the world adds slip noise and counts distance to the next bump."""
        sigma = self._slip_sigma_per_sqrt_m
        if sigma > 0.0:
            if d_left_m != 0.0:
                slip_left_m += sigma * math.sqrt(abs(d_left_m)) * self._slip_normal()
            if d_right_m != 0.0:
                slip_right_m += sigma * math.sqrt(abs(d_right_m)) * self._slip_normal()
        if self._episode_rate_per_m > 0.0:
            share_left, share_right = self._episode_shares(0.5 * (abs(d_left_m) + abs(d_right_m)))
            slip_left_m -= share_left * d_left_m
            slip_right_m -= share_right * d_right_m
        super().move_wheels(d_left_m, d_right_m, slip_left_m, slip_right_m)
        rate_per_m = self.params.nonsystematic.bump_rate_per_m
        if rate_per_m > 0.0:
            self._m_to_bump -= 0.5 * (abs(d_left_m) + abs(d_right_m))
            while self._m_to_bump <= 0.0:
                self._m_to_bump += self._draw_gap(rate_per_m)
                self._start_random_bump()

    def _episode_shares(self, d_m: float) -> tuple[float, float]:
        """The loss fractions of each wheel averaged over the next ``d_m`` of travel (episodes start and
        end inside a step by distance), advancing the episode process."""
        if d_m <= 0.0:
            return 0.0, 0.0
        ns = self.params.nonsystematic
        rng = self._episode_rng
        left = right = 0.0
        remaining = d_m
        while remaining > 0.0:
            if self._episode_left_m > 0.0:
                take = min(remaining, self._episode_left_m)
                self._episode_left_m -= take
                left += self._episode_loss[0] * take
                right += self._episode_loss[1] * take
            else:
                take = min(remaining, self._m_to_episode)
                self._m_to_episode -= take
                if self._m_to_episode <= 0.0:
                    f = min(max(ns.slip_episode_loss_mean + ns.slip_episode_loss_sigma * float(rng.standard_normal()),
                                0.0), 0.9)
                    d = ns.slip_episode_diff_sigma * float(rng.standard_normal())
                    self._episode_loss = (min(max(f - 0.5 * d, 0.0), 0.95), min(max(f + 0.5 * d, 0.0), 0.95))
                    self._episode_left_m = ns.slip_episode_length_m
                    self._m_to_episode = float(rng.exponential(1.0 / self._episode_rate_per_m))
                    self.slip_episodes += 1
            remaining -= take
        return left / d_m, right / d_m

    def _advance(self, t_end: float) -> None:
        t_start = self.t_s
        dt = t_end - t_start
        self.move_wheels(self.v_left_m_s * dt, self.v_right_m_s * dt)
        self.t_s = t_end
        rate_per_s = self.params.nonsystematic.bump_rate_per_s
        if rate_per_s > 0.0:
            self._s_to_bump -= dt
            while self._s_to_bump <= 0.0:
                self._s_to_bump += self._draw_gap(rate_per_s)
                self._start_random_bump(t_start)
        if self._bumps:
            self._apply_bumps(t_start, t_end)

    # -- bumps ----------------------------------------------------------------------
    def _draw_gap(self, rate: float) -> float:
        return float(self._bump_rng.exponential(1.0 / rate)) if rate > 0.0 else math.inf

    def _start_random_bump(self, start_s: float | None = None) -> None:
        ns = self.params.nonsystematic
        heading = ns.bump_heading_sigma_rad * float(self._bump_rng.standard_normal())
        lateral = ns.bump_position_sigma_m * float(self._bump_rng.standard_normal())
        self._start_bump(_Bump(self.t_s if start_s is None else start_s, ns.bump_duration_s, heading, lateral))

    def _start_bump(self, bump: _Bump) -> None:
        self.bumps_applied += 1
        if bump.duration_s == 0.0:
            self._kick(bump.heading_rad, bump.lateral_m)
        else:
            self._bumps.append(bump)

    def _kick(self, heading_rad: float, lateral_m: float) -> None:
        self.theta_rad += heading_rad
        self.x_m -= lateral_m * math.sin(self.theta_rad)
        self.y_m += lateral_m * math.cos(self.theta_rad)

    def _apply_bumps(self, t_start: float, t_end: float) -> None:
        still_active = []
        for bump in self._bumps:
            end_s = bump.start_s + bump.duration_s
            overlap = min(t_end, end_s) - max(t_start, bump.start_s)
            if overlap > 0.0:
                share = overlap / bump.duration_s
                self._kick(bump.heading_rad * share, bump.lateral_m * share)
            if end_s > t_end:
                still_active.append(bump)
        self._bumps = still_active

    def _bump_yaw_rate_rad_s(self) -> float:
        t = self.t_s
        return sum(b.heading_rad / b.duration_s for b in self._bumps if b.start_s <= t < b.start_s + b.duration_s)

    # -- truth ----------------------------------------------------------------------
    def _record(self) -> None:
        sample = TruthSample(self.t_s, self.x_m, self.y_m, self.theta_rad, self.speed_m_s,
                             self.yaw_rate_rad_s + self._bump_yaw_rate_rad_s())
        self.truth.append(sample)
        if self.on_truth is not None:
            self.on_truth(sample)

    def encoder_ticks(self) -> tuple[int, int]:
        """The ticks the encoders count at the clock's now.

        Stepped first: the robot's controller latches its counters at the instant it
        builds a packet. Without the step, a packet built between two world steps
        carried counts up to one step (5 ms) old while its rotation was already
        under way, an emulation artefact that misaligned encoders and gyro.
        """
        with self._lock:
            self.sync()
            return super().encoder_ticks()

    def true_yaw_rate_rad_s(self) -> float:
        """Instantaneous true yaw rate, CCW + (wheel speeds over the true wheelbase, plus bumps)."""
        with self._lock:
            self.sync()
            return self.yaw_rate_rad_s + self._bump_yaw_rate_rad_s()

    def true_heading_rad(self) -> float:
        """True heading, CCW from the map x axis, unwrapped (includes slip and bumps)."""
        with self._lock:
            self.sync()
            return self.theta_rad

    def heading_at(self, t_s: float) -> float:
        """True heading at ``t_s`` (at most now): linear between the kept step ends.

        Heading is linear in time within one step (wheel speeds are constant
        between changes; slip and bump shares are spread over the step), so this
        is what :meth:`true_heading_rad` would have said at ``t_s``, up to where
        slip would have split that step. Without ``heading_history``, or for
        ``t_s`` older than what is kept, it is the nearest kept value.
        """
        with self._lock:
            if t_s > self.t_s:  # not integrated that far yet (else: no new step, no extra slip draws)
                self.sync()
            history = self._heading_history
            if history is None or t_s >= self.t_s:
                return self.theta_rad
            for i in range(len(history) - 1, -1, -1):  # the recent past: a few entries back
                t0, theta0 = history[i]
                if t0 <= t_s:
                    if i + 1 == len(history):
                        return theta0
                    t1, theta1 = history[i + 1]  # t1 > t_s >= t0
                    return theta0 + (theta1 - theta0) * (t_s - t0) / (t1 - t0)
            return history[0][1]

    def true_bearing_deg(self) -> float:
        """True magnetic bearing, degrees clockwise from north, in [0, 360)."""
        with self._lock:
            self.sync()
            return wrap_360(self.params.bearing_at_theta0_deg - math.degrees(self.theta_rad))

    def compass_error_deg(self, true_bearing_deg: float) -> float:
        """The compass's systematic error at a true bearing (for the compass emulator)."""
        return self.params.systematic.compass_error_deg(true_bearing_deg)

    def compass_bearing_deg(self) -> float:
        """What an ideal-noise CMPS03 with this robot's systematic errors reads now."""
        true_bearing = self.true_bearing_deg()
        return wrap_360(true_bearing + self.compass_error_deg(true_bearing))

    def gyro_error_params(self) -> GyroErrorParams:
        """Scale and bias for the gyro emulator."""
        return self.params.systematic.gyro_error_params()

    def truth_now(self) -> TruthSample:
        """The true state at the clock's now (or at the last step without a clock)."""
        with self._lock:
            self.sync()
            return TruthSample(self.t_s, self.x_m, self.y_m, self.theta_rad, self.speed_m_s,
                               self.yaw_rate_rad_s + self._bump_yaw_rate_rad_s())
