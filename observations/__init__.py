"""The contract's observation record and the readers of recorded traffic.

Every source of traffic (the SUMO scenarios, the importers of recorded files, the HTTP ingest)
produces ``Observation`` values, and the detection reads them; this package imports none of them.
"""

from __future__ import annotations

from observations.record import (
    FIELDS,
    POSITION_FIELDS,
    Observation,
    ObservationError,
    observation_from_dict,
)

__all__ = ["FIELDS", "POSITION_FIELDS", "Observation", "ObservationError", "observation_from_dict"]
