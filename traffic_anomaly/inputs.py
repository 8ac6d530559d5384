"""Observations as ``detect`` takes them: a file, a pandas DataFrame, or an iterable of objects.

Each becomes per-agent tracks (``detection.tracks.AgentTrack``) through the one validation of
the contract (``observations.record.observation_from_dict``); an invalid row or item stops the
reading with an ``InputError`` naming it and the field, as ``tas detect`` names the line of a file.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Mapping
from typing import Any, cast

from detection.tracks import AgentTrack, TrackBuilder, read_tracks
from observations.formats import ImportOptions
from observations.record import Observation, ObservationError, observation_from_dict
from traffic_anomaly.records import InputError, frame_records, is_dataframe

Source = str | os.PathLike[str] | Iterable[Mapping[str, Any] | Observation] | Any


def read_input(
    observations: Source,
    fmt: str = "jsonl",
    options: ImportOptions | None = None,
    labels: dict[str, bool] | None = None,
) -> list[AgentTrack]:
    """Per-agent tracks of ``observations``: a path read as ``tas detect`` reads it (``fmt``
    ``jsonl`` or a recorded format, with ``options``; ``labels`` receives a recording's
    labels), a DataFrame with the contract's columns, or an iterable of dicts or
    ``Observation`` values. Each agent's samples must come in strictly increasing time."""
    if isinstance(observations, str | os.PathLike):
        return read_tracks(os.fspath(observations), fmt, options, labels)
    if fmt != "jsonl" or options is not None:
        raise ValueError("format and import_options apply to a path, not to observations in memory")
    if is_dataframe(observations):
        return _tracks(_frame_rows(observations))
    if isinstance(observations, Mapping) or not isinstance(observations, Iterable):
        raise TypeError(
            "observations: expected a path, a pandas DataFrame or an iterable of observation "
            f"objects, got {type(observations).__name__}"
        )
    return _tracks(_items(cast(Iterable[Mapping[str, Any] | Observation], observations)))


def _tracks(rows: Iterator[tuple[str, Observation]]) -> list[AgentTrack]:
    builder = TrackBuilder()
    for where, o in rows:
        try:
            builder.add(o)
        except ObservationError as e:  # time going back within an agent
            raise InputError(where, e.field, e.message) from None
    return builder.tracks()


def _items(items: Iterable[Mapping[str, Any] | Observation]) -> Iterator[tuple[str, Observation]]:
    for k, item in enumerate(items):
        if isinstance(item, Observation):
            yield f"item {k}", item
            continue
        try:
            yield f"item {k}", observation_from_dict(item)
        except ObservationError as e:
            raise InputError(f"item {k}", e.field, e.message) from None


def _frame_rows(df: Any) -> Iterator[tuple[str, Observation]]:
    for where, d in frame_records(df):
        try:
            yield where, observation_from_dict(d)
        except ObservationError as e:
            raise InputError(where, e.field, e.message) from None
