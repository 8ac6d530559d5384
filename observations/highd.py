"""highD (levelXData) recordings: ``XX_tracks.csv`` with ``XX_tracksMeta.csv`` and
``XX_recordingMeta.csv`` beside it, as contract observations (``docs/import.md``).

The tracks file lists one vehicle after the other, so observations in time order need the whole
recording: the reader holds the ten columns it uses, 8 bytes a value (about 80 bytes a row), and
yields the observations frame by frame.

- time ``t = frame / frameRate`` [s] (the recording meta's frame rate, 25 Hz in highD);
- ``x``, ``y`` are the bounding box's upper-left corner in the image plane (y downwards);
  ``width`` is the vehicle's length along x and ``height`` its width;
- driving direction 1 (upper carriageway) runs towards -x: velocities and accelerations are
  negative there; speed is ``|xVelocity|`` and accel ``xAcceleration`` in the driving direction;
- ``precedingId`` 0: no leader (``dhw``, ``thw``, ``ttc`` are then 0, not a gap). The gap is the
  distance from the follower's front to the leader's rear, both boxes at the same frame;
- lanes: ``laneId`` counts from the top of the image; the upper carriageway's lanes are
  ``2 .. U`` (U = number of upper markings), the lower one's ``U + 2 .. U + L``; the rightmost lane
  in the driving direction (lane 0) is the top one upstairs and the bottom one downstairs;
- agent ids ``h<recording>-<id>`` (unique per recording; a vehicle keeps its carriageway).
"""

from __future__ import annotations

import csv
import errno
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from observations.record import Observation
from observations.recorded import (
    CHUNK_ROWS,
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

TRACKS_SPEC = ColumnSpec(
    floats={
        "x": ("x",),
        "y": ("y",),
        "length": ("width",),  # along x: the vehicle's length [m]
        "breadth": ("height",),  # across: the vehicle's width [m]
        "vx": ("xVelocity",),  # [m/s]
        "ax": ("xAcceleration",),  # [m/s^2]
    },
    ints={"frame": ("frame",), "id": ("id",), "preceding": ("precedingId",), "lane": ("laneId",)},
)
LABEL_COLUMNS = ("anomalous", "label")  # optional per-vehicle label column of the tracks meta


@dataclass(frozen=True)
class HighdFiles:
    tracks: Path
    tracks_meta: Path
    recording_meta: Path


@dataclass(frozen=True)
class RecordingMeta:
    recording_id: int
    frame_rate_hz: float
    upper_lanes: int  # lanes of the upper carriageway (driving direction 1)
    lower_lanes: int


def highd_files(path: str | Path) -> HighdFiles:
    """The three files of one recording, from its directory or its ``XX_tracks.csv``."""
    p = Path(path)
    if p.is_dir():
        found = sorted(p.glob("*_tracks.csv"))
        if len(found) != 1:
            raise FileNotFoundError(
                errno.ENOENT,
                f"expected one XX_tracks.csv in the directory, found {len(found)}; "
                "give the tracks file of the recording to import",
                str(p),
            )
        p = found[0]
    if not p.name.endswith("_tracks.csv"):
        raise RecordingError(p, 1, "a highD tracks file is named XX_tracks.csv")
    stem = p.name[: -len("_tracks.csv")]
    files = HighdFiles(
        p, p.with_name(f"{stem}_tracksMeta.csv"), p.with_name(f"{stem}_recordingMeta.csv")
    )
    for f in (files.tracks, files.tracks_meta, files.recording_meta):
        if not f.is_file():
            raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(f))
    return files


def _meta_rows(path: Path) -> Iterator[tuple[int, dict[str, str]]]:
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        for row in reader:
            yield reader.line_num, {k.strip(): (v or "").strip() for k, v in row.items() if k}


def read_recording_meta(path: Path) -> RecordingMeta:
    """Frame rate and lane counts from ``XX_recordingMeta.csv`` (its one data row)."""
    for line, row in _meta_rows(path):
        try:
            upper = [m for m in row["upperLaneMarkings"].split(";") if m]
            lower = [m for m in row["lowerLaneMarkings"].split(";") if m]
            rate = float(row["frameRate"])
            meta = RecordingMeta(int(row["id"]), rate, len(upper) - 1, len(lower) - 1)
        except KeyError as e:
            raise RecordingError(path, 1, f"missing column {e.args[0]}") from None
        except ValueError as e:
            raise RecordingError(path, line, f"malformed row: {e}") from None
        if not rate > 0:
            raise RecordingError(path, line, f"frameRate must be > 0, got {rate:g}")
        return meta
    raise RecordingError(path, 2, "no data row")


def read_tracks_meta(path: Path) -> tuple[dict[int, int], dict[int, bool]]:
    """Every vehicle's driving direction (1 or 2) and, when the file has a label column, label."""
    direction: dict[int, int] = {}
    labels: dict[int, bool] = {}
    for line, row in _meta_rows(path):
        if "drivingDirection" not in row or "id" not in row:
            raise RecordingError(path, 1, "missing column id or drivingDirection")
        try:
            vid, d = int(row["id"]), int(float(row["drivingDirection"]))
        except ValueError as e:
            raise RecordingError(path, line, f"malformed row: {e}") from None
        if d not in (1, 2):
            raise RecordingError(path, line, f"drivingDirection must be 1 or 2, got {d}")
        direction[vid] = d
        col = next((c for c in LABEL_COLUMNS if c in row), None)
        if col is not None:
            labels[vid] = parse_label(row[col], path, line)
    return direction, labels


def read_highd(path: str | Path, *, labels: dict[str, bool] | None = None) -> Iterator[Observation]:
    """Observations of one highD recording in time order; ``labels`` (when given) receives the
    tracks meta's label column, agent id -> anomalous."""
    files = highd_files(path)
    rec = read_recording_meta(files.recording_meta)
    direction, meta_labels = read_tracks_meta(files.tracks_meta)
    cols = read_columns(files.tracks, TRACKS_SPEC)
    prefix = f"h{rec.recording_id:02d}-"
    if labels is not None:
        labels.update({prefix + str(v): a for v, a in meta_labels.items()})
    yield from _convert(cols, rec, direction, files.tracks, prefix)


def _lane_index(lane_id: IntArray, upper: NDArray[np.bool_], rec: RecordingMeta) -> IntArray:
    """Lane 0 = rightmost in the driving direction (see the module's docstring); -1 when the
    laneId lies outside its carriageway."""
    u, low = rec.upper_lanes, rec.lower_lanes
    idx = np.where(upper, lane_id - 2, (u + 2 + low) - lane_id)
    ok = np.where(
        upper, (lane_id >= 2) & (lane_id <= u + 1), (lane_id >= u + 3) & (lane_id <= u + 2 + low)
    )
    return np.where(ok, idx, -1)


def _check(
    cols: Columns, rec: RecordingMeta, direction: dict[int, int], path: Path
) -> tuple[Problems, IntArray, IntArray, NDArray[np.bool_]]:
    """The rows' problems, lane index, leader's row (-1: none) and carriageway (True: upper)."""
    n = cols.ints
    vid, frame, pre, lane_id = n["id"], n["frame"], n["preceding"], n["lane"]
    problems = Problems(cols.line)
    row_dir = np.array([direction.get(i, 0) for i in vid.tolist()], dtype=np.int64)
    problems.check(path, row_dir == 0, lambda i: f"id {vid[i]} is not in the tracks meta")
    upper = row_dir == 1
    lane = _lane_index(lane_id, upper, rec)
    problems.check(
        path,
        (lane < 0) & (row_dir > 0),
        lambda i: (
            f"laneId {lane_id[i]} is not a lane of driving direction {row_dir[i]} "
            "(by the recording meta's lane markings)"
        ),
    )
    lead = row_of(vid, frame, pre, frame)
    problems.check(
        path,
        (pre != 0) & (lead < 0),
        lambda i: f"precedingId {pre[i]} has no row at frame {frame[i]}",
    )
    other_side = (lead >= 0) & (row_dir[np.maximum(lead, 0)] != row_dir)
    problems.check(path, other_side, lambda i: f"precedingId {pre[i]} drives the other way")
    return problems, lane, lead, upper


def _convert(
    cols: Columns, rec: RecordingMeta, direction: dict[int, int], path: Path, prefix: str
) -> Iterator[Observation]:
    v, n = cols.floats, cols.ints
    vid, frame, pre, x, length = n["id"], n["frame"], n["preceding"], v["x"], v["length"]
    problems, lane, lead, upper = _check(cols, rec, direction, path)
    keep = problems.keep(cols.error)
    lead_c = np.maximum(lead, 0)
    if problems.first is not None:  # rows before the problem whose leader's row is after it
        keep &= (pre == 0) | ((lead >= 0) & keep[lead_c])
    sign = np.where(upper, -1.0, 1.0)  # driving direction along x
    rows = np.flatnonzero(keep)
    rows = rows[np.lexsort((vid[rows], frame[rows]))]
    speed, y = np.abs(v["vx"]), v["y"] + 0.5 * v["breadth"]
    for start in range(0, rows.size, CHUNK_ROWS):
        i = rows[start : start + CHUNK_ROWS]
        j = lead_c[i]
        front = np.where(upper[i], x[i], x[i] + length[i])  # [m] the front bumper's x
        lead_rear = np.where(upper[i], x[j] + length[j], x[j])
        yield from observations_of(
            [prefix + str(a) for a in vid[i].tolist()],
            frame[i] / rec.frame_rate_hz,
            speed[i],
            lane[i],
            sign[i] * v["ax"][i],  # [m/s^2] along the driving direction
            [prefix + str(p) if p else None for p in pre[i].tolist()],
            speed[j],
            np.maximum(sign[i] * (lead_rear - front), 0.0),  # [m] front to the leader's rear
            front,
            -y[i],  # [m] y upwards: a right-handed plane
        )
    if problems.first is not None:
        raise problems.first
