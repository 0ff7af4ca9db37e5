"""Optional blocks of error states beside the nine base states, declared per mode.

The base error state (``state.py``) is the design note's nine. A mode may add
named blocks after it; the filter's state is then::

    index   0 .. 8          9 .. 9+n1-1      9+n1 .. 9+n1+n2-1  ...
            base (state.py) | block 1        | block 2         ...

Each block declares, in one :class:`StateBlock`, everything the filter needs
to carry it, so that another block (the accelerometer's bias for update C) is
added the same way as the compass deviation (``deviation.py``) was:

* ``states``: the names, each with its unit (``dev_b_rad``); the error of a
  block state is *truth - estimate*, as for the calibration parameters, so
  feedback adds it (``estimate += dx``) and resets it to zero;
* ``prior_mean`` / ``prior_var``: where the estimate starts and its variance
  (config keys or a calibration file, chosen by the caller);
* F: the block's own rows are the identity (random constants); its
  ``coupling`` declares the entries by which the block's errors enter *base*
  rows in one step, as ``pattern`` (base row, block column) fixed at
  construction and ``values(inc)`` per step (the accelerometer bias enters the
  position rows; the deviation enters none);
* Q: ``rw_var_per_s``, the random-walk variance rate of each state (``q dt`` on
  the diagonal, as the five calibration parameters have);
* H: a measurement that involves a block writes its columns through
  :meth:`StateLayout.columns` (update B of ``ogcd`` writes the deviation's;
  update A and the base H rows have zeros there);
* ``consider``: a block the filter carries without estimating it (Schmidt's
  consider states): every update leaves its estimates at the prior and its own
  covariance as the prediction made it, and updates only its cross-covariance
  with the estimated states (the gain's rows of the block are zero; the Joseph
  form then keeps P positive semi-definite). ``ogc`` carries the compass
  deviation so: its readings are weighted for the deviation's uncertainty and
  for its correlation across headings and over time, which it does not learn.

:class:`StateLayout` puts the blocks of a mode after the base and answers
indices by name. A layout with no blocks is exactly the nine-state filter
(same arrays, same arithmetic: the four paper modes are unchanged).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from .nav import Increments
from .state import N_STATES, PARAMETER_STATES

#: rows of the five calibration parameters (as model.PARAM_ROWS; from state.py, which model.py depends on too)
PARAM_ROWS = tuple(int(s) for s in PARAMETER_STATES)

__all__ = ["Coupling", "StateBlock", "StateLayout"]


@dataclass(frozen=True)
class Coupling:
    """F entries ``F[base_row, block column]`` of one step: positions fixed, values per step."""

    pattern: tuple[tuple[int, int], ...]  # (base row 0..8, column within the block)
    values: Callable[[Increments], tuple[float, ...]]


@dataclass(frozen=True)
class StateBlock:
    """A named block of error states (see the module docstring)."""

    name: str
    states: tuple[str, ...]
    prior_mean: tuple[float, ...]
    prior_var: tuple[float, ...]
    rw_var_per_s: tuple[float, ...]
    coupling: Coupling | None = None
    description: str = ""
    #: carried, not estimated (the module docstring): the gain's rows of the block are zero
    consider: bool = False

    def __post_init__(self) -> None:
        n = len(self.states)
        if n == 0 or len(set(self.states)) != n:
            raise ValueError(f"block {self.name!r}: states must be unique and not empty")
        for what in ("prior_mean", "prior_var", "rw_var_per_s"):
            values = getattr(self, what)
            if len(values) != n or not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
                raise ValueError(f"block {self.name!r}: {what} needs {n} finite numbers, got {values!r}")
        if min(self.prior_var) <= 0.0 or min(self.rw_var_per_s) < 0.0:
            raise ValueError(f"block {self.name!r}: prior variances must be > 0 and random-walk rates >= 0")
        if self.coupling is not None:
            for row, col in self.coupling.pattern:
                if not (0 <= row < N_STATES and 0 <= col < n):
                    raise ValueError(f"block {self.name!r}: coupling entry ({row}, {col}) outside base rows x block")

    @property
    def size(self) -> int:
        return len(self.states)


@dataclass(frozen=True)
class StateLayout:
    """The base nine states followed by ``blocks``, in order."""

    blocks: tuple[StateBlock, ...] = ()
    _offsets: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        offsets: dict[str, int] = {}
        at = N_STATES
        names: set[str] = set()
        for block in self.blocks:
            if block.name in offsets:
                raise ValueError(f"block {block.name!r} twice in one layout")
            clash = names.intersection(block.states)
            if clash:
                raise ValueError(f"state names {sorted(clash)} in two blocks")
            names.update(block.states)
            offsets[block.name] = at
            at += block.size
        object.__setattr__(self, "_offsets", offsets)

    @classmethod
    def of(cls, blocks: Sequence[StateBlock]) -> StateLayout:
        return cls(tuple(blocks))

    @property
    def n_states(self) -> int:
        return N_STATES + sum(b.size for b in self.blocks)

    @property
    def extended(self) -> bool:
        return bool(self.blocks)

    def block(self, name: str) -> StateBlock:
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(f"no block {name!r} in this layout; blocks: {[b.name for b in self.blocks]}")

    def has(self, name: str) -> bool:
        return name in self._offsets

    def columns(self, name: str) -> slice:
        """The indices of block ``name`` in the state vector (and in P's rows and columns)."""
        if name not in self._offsets:
            raise KeyError(f"no block {name!r} in this layout; blocks: {list(self._offsets)}")
        start = self._offsets[name]
        return slice(start, start + self.block(name).size)

    def state_names(self) -> tuple[str, ...]:
        """The names of the block states, in state order (after the base nine)."""
        return tuple(s for b in self.blocks for s in b.states)

    def consider_columns(self) -> tuple[int, ...]:
        """The indices of the consider blocks' states (empty when every block is estimated)."""
        return tuple(i for b in self.blocks if b.consider
                     for i in range(self._offsets[b.name], self._offsets[b.name] + b.size))

    def random_walk_rows(self) -> tuple[int, ...]:
        """Rows with a random walk: the five calibration parameters, then every block state."""
        return PARAM_ROWS + tuple(range(N_STATES, self.n_states))

    def block_rw_var_per_s(self) -> tuple[float, ...]:
        return tuple(v for b in self.blocks for v in b.rw_var_per_s)

    def coupling_pattern(self) -> tuple[tuple[int, int], ...]:
        """Global (row, column) of every block's F coupling entries, in block order."""
        out: list[tuple[int, int]] = []
        for b in self.blocks:
            if b.coupling is not None:
                start = self._offsets[b.name]
                out.extend((row, start + col) for row, col in b.coupling.pattern)
        return tuple(out)

    def coupling_values(self, inc: Increments) -> tuple[float, ...]:
        out: tuple[float, ...] = ()
        for b in self.blocks:
            if b.coupling is not None:
                out += tuple(b.coupling.values(inc))
        return out
