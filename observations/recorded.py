"""What the readers of recorded traffic share: their error, CSV columns with line numbers, labels.

A reader turns one file format into contract ``Observation`` values. An error names the file and
the line (``RecordingError``); a reader that meets one stops there, but every observation it
converted before is still yielded, so ``tas import`` keeps them.
"""

from __future__ import annotations

import csv
import itertools
import math
import warnings
from array import array
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from observations.record import Observation

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

FT_TO_M = 0.3048  # international foot [m]


class RecordingError(ValueError):
    """A recorded-traffic file is invalid; the message reads ``FILE:LINE: message``."""

    def __init__(self, path: str | Path, line: int, message: str) -> None:
        super().__init__(f"{path}:{line}: {message}")
        self.path = str(path)
        self.line = line
        self.message = message


def parse_label(text: str, path: str | Path, line: int) -> bool:
    """A label cell: 1/0, true/false, yes/no (any case)."""
    t = text.strip().lower()
    if t in ("1", "true", "yes"):
        return True
    if t in ("0", "false", "no", ""):
        return False
    raise RecordingError(path, line, f"label {text!r}: expected 1/0, true/false or yes/no")


def gap_or_zero(gap_m: float) -> float:
    """Bumper-to-bumper gaps of overlapping boxes (tracking noise) count as 0 m: the contract's
    gap is >= 0."""
    return gap_m if gap_m > 0.0 else 0.0


@dataclass
class ColumnSpec:
    """The columns a reader needs: contract name -> accepted header names (matched case-blind)."""

    floats: dict[str, tuple[str, ...]]
    ints: dict[str, tuple[str, ...]]
    optional_text: dict[str, tuple[str, ...]] = field(default_factory=dict)


@dataclass
class Columns:
    """Parsed columns, one entry per data row; ``line`` is each row's line in the file."""

    floats: dict[str, FloatArray]
    ints: dict[str, IntArray]
    text: dict[str, list[str]]
    line: IntArray
    error: RecordingError | None  # the bad row that stopped the reading; rows before it are kept

    def __len__(self) -> int:
        return int(self.line.size)


def _header_index(
    header: Sequence[str], names: tuple[str, ...], path: Path, required: bool
) -> int | None:
    lowered = [h.strip().lower() for h in header]
    for name in names:
        if name.lower() in lowered:
            return lowered.index(name.lower())
    if required:
        raise RecordingError(path, 1, f"missing column {' or '.join(names)}")
    return None


def read_columns(
    path: Path,
    spec: ColumnSpec,
    *,
    header: Sequence[str] | None = None,
    whitespace: bool = False,
) -> Columns:
    """Read the columns of ``spec`` from a CSV file into compact arrays (8 bytes a value).

    ``header``: the column names of a file without a header line (then every line is data);
    ``whitespace``: cells are separated by runs of blanks instead of commas.
    """
    with open(path, newline="", encoding="utf-8") as fh:
        rows: Iterator[list[str]]
        rows = (ln.split() for ln in fh) if whitespace else csv.reader(fh)
        first_line = 1
        if header is None:
            header = next(rows, None)
            if header is None:
                raise RecordingError(path, 1, "empty file (expected a header line)")
            first_line = 2
        needed = {**spec.floats, **spec.ints}
        idx = {k: _header_index(header, v, path, True) for k, v in needed.items()}
        tidx = {k: _header_index(header, v, path, False) for k, v in spec.optional_text.items()}
        if all(i is None for i in tidx.values()):
            fast = _numeric_columns(path, spec, idx, first_line, whitespace)
            if fast is not None:
                return fast
        return _parse_rows(rows, path, spec, idx, tidx, first_line)


def _numeric_columns(
    path: Path, spec: ColumnSpec, idx: dict[str, int | None], first_line: int, whitespace: bool
) -> Columns | None:
    """The common case at C speed: ``numpy.loadtxt`` of the wanted columns, every row well
    formed. None when anything is off (a bad cell, a short row, a non-finite value, a blank line
    that would shift the line numbers): the row-by-row parser then names the line."""
    names = [*spec.floats, *spec.ints]
    use = [i for i in (idx[k] for k in names) if i is not None]  # every one is required
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # numpy warns on an empty file
            data = np.loadtxt(
                path,
                dtype=np.float64,
                delimiter=None if whitespace else ",",
                skiprows=first_line - 1,
                usecols=use,
                ndmin=2,
                encoding="utf-8",
            )
    except (ValueError, UserWarning):
        return None
    n = data.shape[0]
    if n == 0 or _count_lines(path) != n + first_line - 1 or not np.isfinite(data).all():
        return None
    ints = data[:, len(spec.floats) :]
    if not np.array_equal(ints, np.round(ints)):
        return None
    floats = {k: data[:, j] for j, k in enumerate(spec.floats)}
    int_cols = {k: ints[:, j].astype(np.int64) for j, k in enumerate(spec.ints)}
    return Columns(floats, int_cols, {}, np.arange(first_line, first_line + n), None)


def _count_lines(path: Path) -> int:
    """Lines of a file (a last line without a newline counts)."""
    n, last = 0, b"\n"
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            n += chunk.count(b"\n")
            last = chunk[-1:]
    return n + (last != b"\n")


def _parse_rows(
    rows: Iterator[list[str]],
    path: Path,
    spec: ColumnSpec,
    idx: dict[str, int | None],
    tidx: dict[str, int | None],
    first_line: int,
) -> Columns:
    fcols = {k: array("d") for k in spec.floats}
    icols = {k: array("q") for k in spec.ints}
    text: dict[str, list[str]] = {k: [] for k, i in tidx.items() if i is not None}
    lines = array("q")
    width = 1 + max(i for i in (*idx.values(), *tidx.values()) if i is not None)
    error: RecordingError | None = None
    fpos = [(fcols[k], idx[k]) for k in spec.floats]
    ipos = [(icols[k], idx[k]) for k in spec.ints]
    tpos = [(text[k], i) for k, i in tidx.items() if i is not None]
    lineno = first_line - 1
    for lineno, row in enumerate(rows, start=first_line):
        if not row or (len(row) == 1 and not row[0].strip()):
            continue  # a blank line
        try:
            if len(row) < width:
                raise ValueError(f"{len(row)} cells, expected at least {width}")
            fv = [float(row[i]) for _, i in fpos]  # type: ignore[index]
            iv = [_int(row[i]) for _, i in ipos]  # type: ignore[index]
        except ValueError as e:
            error = RecordingError(path, lineno, f"malformed row: {e}")
            break
        bad = next((k for k, v in zip(spec.floats, fv, strict=True) if not math.isfinite(v)), None)
        if bad is not None:
            error = RecordingError(path, lineno, f"malformed row: {bad} is not finite")
            break
        for (col, _), v in zip(fpos, fv, strict=True):
            col.append(v)
        for (icol, _), n in zip(ipos, iv, strict=True):
            icol.append(n)
        for tcol, i in tpos:
            tcol.append(row[i] if i < len(row) else "")
        lines.append(lineno)
    floats = {k: np.frombuffer(a, dtype=np.float64) for k, a in fcols.items()}
    ints = {k: np.frombuffer(a, dtype=np.int64) for k, a in icols.items()}
    return Columns(floats, ints, text, np.frombuffer(lines, dtype=np.int64), error)


def _int(text: str) -> int:
    """An integer cell; NGSIM writes some integers as ``12.0``."""
    try:
        return int(text)
    except ValueError:
        x = float(text)
        if not x.is_integer():
            raise ValueError(f"{text!r} is not an integer") from None
        return int(x)


def row_of(
    vehicle: IntArray, frame: IntArray, want_vehicle: IntArray, want_frame: IntArray
) -> IntArray:
    """For each wanted (vehicle, frame), the index of the row that holds it; -1 when none does.

    Vehicles and frames are non-negative integers below 2**31 (one 64-bit key per row)."""
    if vehicle.size == 0:
        return np.full(want_vehicle.size, -1, dtype=np.int64)
    key = (vehicle.astype(np.int64) << 31) | frame.astype(np.int64)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    want = (want_vehicle.astype(np.int64) << 31) | want_frame.astype(np.int64)
    pos = np.minimum(np.searchsorted(sorted_key, want), sorted_key.size - 1)
    return np.where(sorted_key[pos] == want, order[pos], -1).astype(np.int64)


@dataclass
class Problems:
    """Row checks of a reader: the first failing row (by line) stops the conversion there."""

    line: IntArray  # (N,) each row's line
    first: RecordingError | None = None

    def check(
        self, path: str | Path, bad: NDArray[np.bool_], message: Callable[[int], str]
    ) -> None:
        """Record the first row of ``bad`` when it lies before the first problem so far;
        ``message(i)`` describes row ``i``."""
        rows = np.flatnonzero(bad)
        if rows.size == 0:
            return
        i = int(rows[np.argmin(self.line[rows])])
        line = int(self.line[i])
        if self.first is None or line < self.first.line:
            self.first = RecordingError(path, line, message(i))

    def keep(self, parse_error: RecordingError | None) -> NDArray[np.bool_]:
        """Rows before the first problem (the parse error or a failed check), and that problem."""
        if parse_error is not None and (self.first is None or parse_error.line < self.first.line):
            self.first = parse_error
        if self.first is None:
            return np.ones(self.line.size, dtype=bool)
        return self.line < self.first.line


CHUNK_ROWS = 65536  # rows turned into Python values at a time (bounds the readers' memory)


def observations_of(
    agent: Sequence[str],
    t: FloatArray,
    speed: FloatArray,
    lane: IntArray,
    accel: FloatArray,
    leader: Sequence[str | None],
    leader_speed: FloatArray,
    gap: FloatArray,
    x: FloatArray,
    y: FloatArray,
    pos: FloatArray | None = None,
) -> Iterator[Observation]:
    """Observations of one chunk of rows, every argument with one entry a row; where ``leader``
    is None, ``leader_speed`` and ``gap`` are ignored (the observation carries None)."""
    p = itertools.repeat(None) if pos is None else pos.tolist()
    cols = zip(
        agent,
        t.tolist(),
        speed.tolist(),
        lane.tolist(),
        accel.tolist(),
        leader,
        leader_speed.tolist(),
        gap.tolist(),
        x.tolist(),
        y.tolist(),
        p,
        strict=False,
    )
    for a, ti, s, la, ac, ld, ls, g, xi, yi, pi in cols:
        if ld is None:
            yield Observation(a, ti, s, la, ac, None, None, None, xi, yi, pi)
        else:
            yield Observation(a, ti, s, la, ac, ld, ls, g, xi, yi, pi)
