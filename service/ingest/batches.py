"""What the store accepts: a batch validated as a whole, and how it is refused or made durable."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from observations.record import Observation, ObservationError, observation_from_dict
from service.ingest.clock import Evidence

if TYPE_CHECKING:
    from service.ingest.producers import ProducerRun


class Journal(Protocol):
    """Where accepted batches are made durable before they are applied (``ObservationLog``),
    with the producer's run a batch opens, and the batches refused for the clock are kept as
    the clock rule's evidence."""

    def append(self, batch: Sequence[Observation], opened: ProducerRun | None = None) -> None: ...

    def append_refusal(self, evidence: Evidence) -> None: ...


REASONS = ("field", "time_order", "clock")  # why a batch was refused (metrics label)


class BatchError(ValueError):
    """Item ``index`` of a batch is invalid in ``field``; nothing of the batch was stored.
    ``reason``: one of ``REASONS``."""

    def __init__(self, index: int, field: str, message: str, reason: str = "field") -> None:
        super().__init__(f"observations[{index}].{field}: {message}")
        self.index = index
        self.field = field
        self.message = message
        self.reason = reason


@dataclass(frozen=True)
class ClockRefusals:
    """Batches refused for the clock: how many since start, and the latest (for ``/healthz``)."""

    count: int = 0
    last_wall_s: float | None = None  # time.monotonic() of the latest
    last_message: str = ""


def validate_batch(items: Sequence[Any]) -> list[Observation]:
    """Parse every item with the contract's validation; ``BatchError`` at the first bad one."""
    out: list[Observation] = []
    for i, item in enumerate(items):
        if not isinstance(item, Mapping):
            raise BatchError(i, "observation", "must be a JSON object")
        try:
            out.append(observation_from_dict(item))
        except ObservationError as e:
            raise BatchError(i, e.field, e.message) from None
    return out
