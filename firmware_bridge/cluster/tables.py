"""Parquet tables of plain rows, with declared columns (pyarrow, from the cluster extra).

A table is a list of :class:`Column` (name, type, meaning): the schema is fixed by
the declaration, not guessed from the rows, so that every file of one command has
the same columns and types (a column whose rows are all null stays typed). The file
is written under a temporary name in its folder and renamed when whole.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from firmware_bridge.runtime.outputs import atomic_path

__all__ = ["Column", "write_table", "TYPES"]

#: the column types used, by name
TYPES = ("int64", "float64", "string", "bool", "timestamp")


@dataclass(frozen=True)
class Column:
    name: str
    type: str  # one of TYPES; "timestamp" is integer nanoseconds since the epoch, UTC
    meaning: str

    def __post_init__(self) -> None:
        if self.type not in TYPES:
            raise ValueError(f"column {self.name}: type must be one of {TYPES}, got {self.type!r}")


def _schema(columns: Sequence[Column]) -> Any:
    import pyarrow as pa

    types = {"int64": pa.int64(), "float64": pa.float64(), "string": pa.string(), "bool": pa.bool_(),
             "timestamp": pa.timestamp("ns", tz="UTC")}
    return pa.schema([pa.field(c.name, types[c.type], nullable=True) for c in columns])


def write_table(path: str, rows: Sequence[Mapping[str, Any]], columns: Sequence[Column]) -> int:
    """Write ``rows`` (dicts with the columns' names; missing keys are null) to a Parquet file at ``path``;
    returns the number of rows. ValueError if a row has a key that is not a column."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = {c.name for c in columns}
    for row in rows:
        extra = set(row) - names
        if extra:
            raise ValueError(f"row has keys that are not columns: {', '.join(sorted(extra))}")
    data = {c.name: [row.get(c.name) for row in rows] for c in columns}
    table = pa.Table.from_pydict(data, schema=_schema(columns))
    with atomic_path(path) as tmp:
        pq.write_table(table, str(tmp))
    return len(rows)
