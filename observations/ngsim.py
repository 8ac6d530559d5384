"""NGSIM US-101 / I-80 vehicle trajectories as contract observations (``docs/import.md``).

Reads the CSV with a header (``Vehicle_ID, Frame_ID, ..., Preceding, Space_Headway, ...``; the
spellings ``Preceeding`` and ``Space_Hdwy`` and any letter case are accepted, and a ``Location``
column when several sites share the file) and the original whitespace-separated ``.txt`` files
without a header (their 18 columns in the published order).

A follower's leader speed is only in the leader's own row, so the reader holds the eleven columns
it uses, 8 bytes a value (about 90 bytes a row), and yields the observations frame by frame.

- feet and ft/s (ft/s^2) to metres and m/s (m/s^2); ``t = Frame_ID / 10`` [s] (10 Hz);
- ``Lane_ID`` 1 is the leftmost lane; lane 0 of the contract is the rightmost: ``lane = n -
  Lane_ID`` with n the section's lane count (``lanes``; default: the largest ``Lane_ID`` of the
  site, which counts the ramps and the auxiliary lane as the rightmost lanes);
- ``Preceding`` 0: no leader; otherwise the gap is ``Space_Headway`` (front to front) minus the
  leader's ``v_Length``;
- vehicle ids repeat across files and, after a while, within one: agent ids are
  ``<file stem>-<Vehicle_ID>``, and ``-2``, ``-3``, ... are appended each time the id reappears
  after more than ``REUSE_GAP_S`` without a sample.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from observations.record import Observation
from observations.recorded import (
    CHUNK_ROWS,
    FT_TO_M,
    Columns,
    ColumnSpec,
    IntArray,
    Problems,
    RecordingError,
    observations_of,
    parse_label,
    read_columns,
    row_of,
)

FRAME_S = 0.1  # [s] NGSIM's 10 Hz
REUSE_GAP_S = 5.0  # [s] a vehicle id absent this long and seen again is another vehicle
TXT_COLUMNS = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
)
SPEC = ColumnSpec(
    floats={
        "local_x": ("Local_X",),  # [ft] lateral, from the left edge of the section
        "local_y": ("Local_Y",),  # [ft] longitudinal, front of the vehicle
        "length": ("v_Length",),  # [ft]
        "speed": ("v_Vel",),  # [ft/s]
        "accel": ("v_Acc",),  # [ft/s^2]
        "headway": ("Space_Headway", "Space_Hdwy"),  # [ft] front to front
    },
    ints={
        "vehicle": ("Vehicle_ID",),
        "frame": ("Frame_ID",),
        "lane": ("Lane_ID",),
        "preceding": ("Preceding", "Preceeding"),
    },
    optional_text={"location": ("Location",), "label": ("Anomalous", "label")},
)
_SITE_STRIDE = 1_000_000  # vehicle key = site * stride + Vehicle_ID


def read_ngsim(
    path: str | Path, *, lanes: int | None = None, labels: dict[str, bool] | None = None
) -> Iterator[Observation]:
    """Observations of one NGSIM trajectory file in time order; ``labels`` (when given) receives
    the optional label column, agent id -> anomalous (any of its rows)."""
    p = Path(path)
    with open(p, encoding="utf-8") as fh:
        first = fh.readline()
    has_header = any(c.isalpha() for c in first)
    cols = read_columns(
        p, SPEC, header=None if has_header else TXT_COLUMNS, whitespace="," not in first
    )
    yield from _convert(cols, p, lanes, labels)


def _sites(cols: Columns) -> tuple[IntArray, list[str]]:
    names = cols.text.get("location")
    if names is None:
        return np.zeros(len(cols), dtype=np.int64), [""]
    uniq, code = np.unique(np.array(names, dtype=object).astype(str), return_inverse=True)
    return code.astype(np.int64), [str(u) for u in uniq]


def _segments(key: IntArray, frame: IntArray) -> IntArray:
    """Each row's segment number of its vehicle id: 0, then +1 at every gap > REUSE_GAP_S."""
    order = np.lexsort((frame, key))
    k, f = key[order], frame[order]
    new_vehicle = np.r_[True, k[1:] != k[:-1]]
    new_segment = np.r_[False, (f[1:] - f[:-1]) * FRAME_S > REUSE_GAP_S] & ~new_vehicle
    count = np.cumsum(new_segment)
    start = np.maximum.accumulate(np.where(new_vehicle, np.arange(k.size), 0))
    seg = np.empty(k.size, dtype=np.int64)
    seg[order] = count - count[start]
    return seg


def _agent_ids(
    stem: str, sites: list[str], site: IntArray, vehicle: IntArray, seg: IntArray
) -> list[str]:
    names = [f"{stem}-{s}-" if s else f"{stem}-" for s in sites]
    return [
        f"{names[c]}{v}" if k == 0 else f"{names[c]}{v}-{k + 1}"
        for c, v, k in zip(site.tolist(), vehicle.tolist(), seg.tolist(), strict=True)
    ]


def _check(
    cols: Columns, path: Path, site: IntArray, n_sites: int, lanes: int | None
) -> tuple[Problems, IntArray, IntArray, IntArray]:
    """The rows' problems, vehicle keys, lane counts and leader's row (-1: none)."""
    n = cols.ints
    vehicle, frame, lane_id, pre = n["vehicle"], n["frame"], n["lane"], n["preceding"]
    problems = Problems(cols.line)
    problems.check(
        path,
        (vehicle < 1) | (vehicle >= _SITE_STRIDE) | (frame < 0),
        lambda i: f"Vehicle_ID {vehicle[i]} or Frame_ID {frame[i]} out of range",
    )
    key = site * _SITE_STRIDE + np.clip(vehicle, 0, _SITE_STRIDE - 1)
    n_lanes = np.zeros(n_sites, dtype=np.int64)
    np.maximum.at(n_lanes, site, lane_id)
    n_row = np.full(len(cols), lanes) if lanes is not None else n_lanes[site]
    problems.check(
        path,
        (lane_id < 1) | (lane_id > n_row),
        lambda i: f"Lane_ID {lane_id[i]} outside 1..{n_row[i]}",
    )
    first_of = row_of(key, frame, key, frame)
    problems.check(
        path,
        first_of != np.arange(len(cols)),
        lambda i: f"a second row of Vehicle_ID {vehicle[i]} at Frame_ID {frame[i]}",
    )
    lead = row_of(key, frame, site * _SITE_STRIDE + np.clip(pre, 0, _SITE_STRIDE - 1), frame)
    problems.check(
        path,
        (pre != 0) & (lead < 0),
        lambda i: f"Preceding {pre[i]} has no row at Frame_ID {frame[i]}",
    )
    return problems, key, n_row, lead


def _convert(
    cols: Columns, path: Path, lanes: int | None, labels: dict[str, bool] | None
) -> Iterator[Observation]:
    v, n = cols.floats, cols.ints
    vehicle, frame, lane_id, pre = n["vehicle"], n["frame"], n["lane"], n["preceding"]
    site, site_names = _sites(cols)
    problems, key, n_row, lead = _check(cols, path, site, len(site_names), lanes)
    keep = problems.keep(cols.error)
    lead_c = np.maximum(lead, 0)
    if problems.first is not None:  # rows before the problem whose leader's row is after it
        keep &= (pre == 0) | ((lead >= 0) & keep[lead_c])
    seg = _segments(key, frame)

    def agents(i: IntArray) -> list[str]:
        return _agent_ids(path.stem, site_names, site[i], vehicle[i], seg[i])

    if labels is not None and "label" in cols.text:
        kept = np.flatnonzero(keep)
        for r, a in zip(kept.tolist(), agents(kept), strict=True):
            label = parse_label(cols.text["label"][r], path, int(cols.line[r]))
            labels[a] = labels.get(a, False) or label
    rows = np.flatnonzero(keep)
    rows = rows[np.lexsort((vehicle[rows], site[rows], frame[rows]))]
    speed = np.abs(v["speed"]) * FT_TO_M  # [m/s]
    for start in range(0, rows.size, CHUNK_ROWS):
        i = rows[start : start + CHUNK_ROWS]
        j = lead_c[i]
        lead_names = agents(j)
        pos = v["local_y"][i] * FT_TO_M  # [m] along the section
        yield from observations_of(
            agents(i),
            frame[i].astype(np.float64) * FRAME_S,
            speed[i],
            n_row[i] - lane_id[i],
            v["accel"][i] * FT_TO_M,  # [m/s^2]
            [a if p else None for a, p in zip(lead_names, pre[i].tolist(), strict=True)],
            speed[j],
            np.maximum((v["headway"][i] - v["length"][j]) * FT_TO_M, 0.0),  # [m] bumper to bumper
            pos,
            -v["local_x"][i] * FT_TO_M,  # [m] y to the left: a right-handed plane
            pos,
        )
    if problems.first is not None:
        raise problems.first


__all__ = ["REUSE_GAP_S", "RecordingError", "read_ngsim"]
