"""Streaming reader of observation files (``.jsonl``, one contract observation per line, or a
recording that an importer of ``observations.formats`` converts on the way).

The file is read line by line; each line is validated with ``observation_from_dict`` and its
values are appended to per-agent column buffers (``array.array``: 8 bytes per value), so a file of
millions of lines never becomes millions of Python objects held at once. Blank lines are skipped.

Errors name the place: ``FILE:LINE: field: message`` (``ObservationFileError``). Time must be
strictly increasing per agent; a sample whose ``t`` is not later than the agent's previous one is
an error naming its line.
"""

from __future__ import annotations

import json
from array import array
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from observations.formats import ImportOptions, read_recording
from observations.record import Observation, ObservationError, observation_from_dict

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class ObservationFileError(ValueError):
    """A line of an observation file is invalid; the message reads ``FILE:LINE: field: message``."""

    def __init__(self, path: str, line: int, field: str, message: str) -> None:
        super().__init__(f"{path}:{line}: {field}: {message}")
        self.path = path
        self.line = line
        self.field = field
        self.message = message


@dataclass(frozen=True)
class AgentTrack:
    """All samples of one agent in time order; every array has shape (T,).

    Missing values are NaN: ``accel_mps2`` when the sample carried none, ``leader_speed_mps`` and
    ``gap_m`` when there was no leader.
    """

    agent_id: str
    t_s: FloatArray
    speed_mps: FloatArray
    accel_mps2: FloatArray
    lane: IntArray
    leader_speed_mps: FloatArray
    gap_m: FloatArray

    def __len__(self) -> int:
        return int(self.t_s.size)

    def segments(self, max_step_s: float) -> list[slice]:
        """Index ranges of the trajectory pieces between time holes longer than ``max_step_s``."""
        if self.t_s.size == 0:
            return []
        cuts = np.flatnonzero(np.diff(self.t_s) > max_step_s) + 1
        bounds = [0, *cuts.tolist(), int(self.t_s.size)]
        return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]

    def piece(self, idx: slice) -> AgentTrack:
        """The samples in ``idx``."""
        return AgentTrack(
            self.agent_id,
            self.t_s[idx],
            self.speed_mps[idx],
            self.accel_mps2[idx],
            self.lane[idx],
            self.leader_speed_mps[idx],
            self.gap_m[idx],
        )

    def subsample(self, period_s: float) -> AgentTrack:
        """Keep the samples that start a new period of ``period_s`` seconds (greedy, in time order).

        ``accel_mps2`` is set to NaN so the acceleration is re-derived over the coarser step.
        """
        if period_s <= 0:
            raise ValueError("period_s must be > 0")
        keep: list[int] = []
        last = -np.inf
        for k, t in enumerate(self.t_s.tolist()):
            if t - last >= period_s - 1e-9:
                keep.append(k)
                last = t
        idx = np.asarray(keep, dtype=np.int64)
        return AgentTrack(
            self.agent_id,
            self.t_s[idx],
            self.speed_mps[idx],
            np.full(idx.size, np.nan),
            self.lane[idx],
            self.leader_speed_mps[idx],
            self.gap_m[idx],
        )


class _Columns:
    """Growing column buffers of one agent."""

    __slots__ = ("t", "speed", "accel", "lane", "leader_speed", "gap")

    def __init__(self) -> None:
        self.t = array("d")
        self.speed = array("d")
        self.accel = array("d")
        self.lane = array("q")
        self.leader_speed = array("d")
        self.gap = array("d")

    def append(self, o: Observation) -> None:
        nan = float("nan")
        self.t.append(o.t)
        self.speed.append(o.speed)
        self.accel.append(nan if o.accel is None else o.accel)
        self.lane.append(o.lane)
        self.leader_speed.append(nan if o.leader_speed is None else o.leader_speed)
        self.gap.append(nan if o.gap is None else o.gap)

    def track(self, agent_id: str) -> AgentTrack:
        def f(a: array[float]) -> FloatArray:
            return np.frombuffer(a, dtype=np.float64).copy()

        return AgentTrack(
            agent_id,
            f(self.t),
            f(self.speed),
            f(self.accel),
            np.frombuffer(self.lane, dtype=np.int64).copy(),
            f(self.leader_speed),
            f(self.gap),
        )


class TrackBuilder:
    """Accumulates observations into per-agent tracks, checking time order per agent."""

    def __init__(self) -> None:
        self._cols: dict[str, _Columns] = {}

    def add(self, o: Observation) -> None:
        """Append one observation; raises ObservationError("t", ...) when time goes back."""
        cols = self._cols.get(o.agent_id)
        if cols is None:
            cols = self._cols[o.agent_id] = _Columns()
        elif o.t <= cols.t[-1]:
            raise ObservationError(
                "t",
                f"not after the previous sample of agent {o.agent_id!r} "
                f"(t={o.t:g} <= {cols.t[-1]:g}); times must be strictly increasing per agent",
            )
        cols.append(o)

    def tracks(self) -> list[AgentTrack]:
        """The tracks in order of first appearance."""
        return [c.track(agent_id) for agent_id, c in self._cols.items()]


def _parse_lines(lines: Iterable[str], path: str) -> Iterator[tuple[int, Observation]]:
    for lineno, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text:
            continue
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as e:
            raise ObservationFileError(path, lineno, "json", f"invalid JSON ({e.msg})") from None
        try:
            yield lineno, observation_from_dict(obj)
        except ObservationError as e:
            raise ObservationFileError(path, lineno, e.field, e.message) from None


def read_tracks(
    path: str | Path,
    fmt: str = "jsonl",
    options: ImportOptions | None = None,
    labels: dict[str, bool] | None = None,
) -> list[AgentTrack]:
    """Read an observation file into per-agent tracks (streaming).

    ``fmt`` is ``jsonl`` (the contract's observations, one per line) or a recorded format of
    ``observations.formats`` (``fcd``, ``highd``, ``ngsim``) read through its importer with
    ``options``; ``labels`` then receives the recording's labels. Raises FileNotFoundError for a
    missing file, ObservationFileError for a bad line of a ``.jsonl`` file and RecordingError
    (``FILE:LINE: message``) for a bad row of a recording.
    """
    name = str(path)
    builder = TrackBuilder()
    if fmt != "jsonl":
        for o in read_recording(fmt, path, options, labels):
            try:
                builder.add(o)
            except ObservationError as e:  # a reader emits each agent's samples in time order
                raise ValueError(f"{name}: agent {o.agent_id}: {e}") from None
        return builder.tracks()
    with open(path, encoding="utf-8") as fh:
        for lineno, obs in _parse_lines(fh, name):
            try:
                builder.add(obs)
            except ObservationError as e:
                raise ObservationFileError(name, lineno, e.field, e.message) from None
    return builder.tracks()


def tracks_from_observations(observations: Iterable[Observation]) -> list[AgentTrack]:
    """Per-agent tracks of in-memory observations (each agent's samples in increasing time)."""
    builder = TrackBuilder()
    for o in observations:
        builder.add(o)
    return builder.tracks()


def write_observations(path: str | Path, observations: Iterable[Observation]) -> int:
    """Write observations as ``.jsonl``; returns the number of lines written."""
    n = 0
    with open(path, "w", encoding="utf-8") as fh:
        for o in observations:
            fh.write(json.dumps(o.to_dict(), separators=(",", ":")) + "\n")
            n += 1
    return n
