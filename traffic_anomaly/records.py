"""Observation objects from a pandas DataFrame, for ``detect`` and ``Client.post_observations``.

A DataFrame's columns are the contract's fields (``observations.record.FIELDS``); an empty cell
(NaN, None, pandas' NA) of an optional field is null; integer ids are their decimal strings
(pandas reads numeric-looking ids as numbers). pandas is never imported here: a DataFrame is
recognised only when pandas is already loaded.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterator
from typing import Any

from observations.record import FIELDS

# the fields a DataFrame may leave empty: optional, or null without a leader
NULLABLE = ("accel", "leader_id", "leader_speed", "gap", "x", "y", "pos")
IDS = ("agent_id", "leader_id")


class InputError(ValueError):
    """A row of a DataFrame or an item of an iterable is not a valid observation; the message
    reads ``row 17 (index 'a'): gap: ...`` or ``item 3: gap: ...``."""

    def __init__(self, where: str, field: str, message: str) -> None:
        super().__init__(f"{where}: {field}: {message}")
        self.where = where
        self.field = field
        self.message = message


def is_dataframe(obj: Any) -> bool:
    """Whether ``obj`` is a pandas DataFrame (False, without importing pandas, when it is not
    loaded: then nothing can be one)."""
    pd = sys.modules.get("pandas")
    return pd is not None and isinstance(obj, pd.DataFrame)


def frame_records(df: Any) -> Iterator[tuple[str, dict[str, Any]]]:
    """Every row of ``df`` as (``row 17 (index 'a')``, its observation object), in row order;
    ``InputError`` for a column that is not a field. The values are not validated here."""
    columns = [str(c) for c in df.columns]
    unknown = [c for c in columns if c not in FIELDS]
    if unknown:
        raise InputError(
            "columns",
            unknown[0],
            f"not an observation field (the fields: {', '.join(FIELDS)}); select the "
            "observation columns, e.g. df[[...]]",
        )
    values = [df[c].tolist() for c in columns]  # Python scalars, not numpy's
    na = sys.modules["pandas"].NA  # the empty cell of pandas' nullable dtypes
    index = df.index.tolist()
    for k, row in enumerate(zip(*values, strict=True)):
        d = {c: _cell(c, v, na) for c, v in zip(columns, row, strict=True)}
        yield f"row {k} (index {index[k]!r})", d


def _cell(column: str, v: Any, na: Any) -> Any:
    if column in NULLABLE and (v is na or (isinstance(v, float) and math.isnan(v))):
        return None
    if column in IDS and not isinstance(v, bool):
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float) and v.is_integer():  # an id column with gaps: pandas' floats
            return str(int(v))
    return v
