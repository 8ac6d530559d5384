"""One entry to the readers of recorded traffic: format name -> a generator of observations."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from observations.fcd import DEFAULT_LENGTH_M, read_fcd, vtype_lengths
from observations.highd import read_highd
from observations.ngsim import read_ngsim
from observations.record import Observation

RECORDED_FORMATS = ("fcd", "highd", "ngsim")


@dataclass(frozen=True)
class ImportOptions:
    """The readers' options; each reader uses its own and ignores the others."""

    length_m: float = DEFAULT_LENGTH_M  # fcd: vehicle length when no vType gives one [m]
    vtypes: str | None = None  # fcd: a route or additional file whose vTypes give lengths
    anomalous_vtype: str | None = None  # fcd: glob on the vehicle type; matches are anomalous
    lanes: int | None = None  # ngsim: lanes of the section (default: the largest Lane_ID)


def read_recording(
    fmt: str,
    path: str | Path,
    options: ImportOptions | None = None,
    labels: dict[str, bool] | None = None,
) -> Iterator[Observation]:
    """The observations of a recording of format ``fmt`` (one of ``RECORDED_FORMATS``), in time
    order; ``labels`` receives agent id -> anomalous where the source has labels. Raises
    ``RecordingError`` (naming file and line) after the observations converted before it."""
    o = options or ImportOptions()
    if fmt == "fcd":
        if not o.length_m > 0:
            raise ValueError(f"--length must be > 0, got {o.length_m:g}")
        lengths = vtype_lengths(o.vtypes) if o.vtypes else None
        return read_fcd(
            path,
            length_m=o.length_m,
            vtype_length_m=lengths,
            anomalous_vtype=o.anomalous_vtype,
            labels=labels,
        )
    if fmt == "highd":
        return read_highd(path, labels=labels)
    if fmt == "ngsim":
        if o.lanes is not None and o.lanes < 1:
            raise ValueError(f"--lanes must be >= 1, got {o.lanes}")
        return read_ngsim(path, lanes=o.lanes, labels=labels)
    raise ValueError(f"unknown format {fmt!r}; expected one of {', '.join(RECORDED_FORMATS)}")
