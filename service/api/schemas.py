"""The HTTP API's JSON bodies as pydantic models, for the OpenAPI document and response checks.

The routes build plain dicts (``service.solving.results``); FastAPI validates them against these
models on the way out, so what ``/openapi.json`` declares is what clients get (schemathesis checks
it in ``tests/service/test_openapi_fuzz.py``). Every model allows extra fields: additive fields are
part of the contract (``shared/CONTRACT.md``) and must not be dropped by an older model.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from observations.record import BOUNDS
from observations.source import SOURCE_MAX, SOURCE_PATTERN
from service.ingest.producers import EMBEDDED


class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class Message(_Open):
    """An error with one message: 401, 404, 503."""

    detail: str


class ErrorItem(_Open):
    """What was wrong and where: ``loc`` e.g. ["body", "observations", 3, "speed"]."""

    loc: list[str | int]
    msg: str
    type: str


class ErrorList(_Open):
    """An error naming each invalid part: 413, 422 (also FastAPI's own query checks)."""

    detail: list[ErrorItem]


class Health(_Open):
    status: str = Field(description='"ok" or "degraded"')
    reason: str | None = Field(default=None, description="why degraded (only then)")
    solved: bool = Field(description="an answer exists")


class Solve(_Open):
    """The solve summary (``service.solving.results.SolveSummary``)."""

    status: str
    seconds: float
    iterations: int
    warm_start: bool
    method: str
    agents: int
    solver_seconds: float | None = None
    objective: float | None = None
    transitions: int = 0
    message: str | None = None
    solver: str = ""
    blocks: int = 0
    backend: str = Field(
        default="", description="where the subproblems ran: threads, processes, ray"
    )
    nodes: int = Field(default=0, description="nodes of the cluster the subproblems ran on")
    cpus: float = Field(default=0.0, description="CPUs of that cluster")
    rounds: int = Field(default=0, description="rounds of the decomposition")
    master_seconds: float = Field(default=0.0, description="time in the master [s]")
    subproblem_seconds: float = Field(default=0.0, description="time solving subproblems [s]")
    transfer_seconds: float = Field(
        default=0.0, description="time shipping batches, points and cuts [s]"
    )
    retried_batches: int = Field(default=0, description="batches re-sent after a worker was lost")
    cached: bool = Field(
        default=False,
        description="the window's counts were those of the last optimal fit: its answer stands",
    )


class Window(_Open):
    start: float | None
    end: float | None
    agents: int
    transitions: int
    taken_at: str | None = Field(
        default=None,
        description="ISO-8601, UTC: when the solve read the window; every batch accepted "
        "before is in it",
    )


class Stale(_Open):
    stale: bool = Field(description="the latest solve did not replace this answer")
    stale_reason: str | None


class Reward(Stale):
    states: list[str]
    r0: list[float]
    solved_at: str = Field(description="ISO-8601, UTC")
    window: Window
    solve: Solve
    threshold: float
    metric: str


class HistoryPoint(_Open):
    t: float
    score: float


class ExplainedState(_Open):
    """One state behind an agent's score (``detection.explain``); shares in [0, 1]."""

    state: str
    text: str
    share: float
    majority_share: float
    contribution: float
    action: str
    majority_action: str


class ExplainedShare(_Open):
    """One feature behind the chi-square score (``detection.explain``)."""

    share: str
    text: str
    value: float
    majority_value: float
    contribution: float


class Explanation(_Open):
    """Why the agent scores what it scores: a sentence and the states that add most (for the
    chi-square score: every share with its contribution, and the states it spends most time in)."""

    summary: str
    states: list[ExplainedState]
    shares: list[ExplainedShare] | None = None


class Agent(_Open):
    """An agent object (``service.solving.results.AgentResult.to_dict``)."""

    agent_id: str
    distance: float
    score: float
    flagged: bool
    flagged_since: float | None
    history: list[HistoryPoint]
    visited_states: list[str]
    reward: dict[str, float]
    slack: float
    samples: int
    transitions: int
    last_t: float
    source: str | None = Field(
        default=None, description="the producer that sent the agent (null: the unnamed stream)"
    )
    run: int | None = Field(default=None, description="the producer's run (null: unnamed)")
    explanation: Explanation | None = Field(
        default=None, description="words and numbers behind the score (null: not computed)"
    )


class AgentPage(Stale):
    threshold: float
    total: int
    agents: list[Agent]


class Anomalies(Stale):
    threshold: float
    agents: list[Agent]


class Accepted(_Open):
    accepted: int


class Scenario(_Open):
    enabled: bool
    settings: dict[str, Any] | None = None
    runs_started: int | None = None
    failure: str | None = None
    labels: dict[str, bool] | None = None


def _nullable(schema: dict[str, Any]) -> dict[str, Any]:
    return {"anyOf": [schema, {"type": "null"}]}


def _bounded(name: str, kind: str = "number") -> dict[str, Any]:
    """The field's JSON schema with the record's bounds (``observations.record.BOUNDS``)."""
    lo, hi = BOUNDS[name]
    return {"type": kind, "minimum": lo, "maximum": hi}


_ID: dict[str, Any] = {"type": "string", "minLength": 1, "maxLength": 128}
# CONTRACT.md section 1, the fields of observations.record.FIELDS (a test keeps them
# equal); that module checks each item (422 naming index and field) with the same bounds
OBSERVATION_PROPERTIES: dict[str, dict[str, Any]] = {
    "agent_id": _ID,
    "t": _bounded("t"),
    "speed": _bounded("speed"),
    "accel": _nullable(_bounded("accel")),
    "lane": _bounded("lane", "integer"),
    "leader_id": _nullable(_ID),
    "leader_speed": _nullable(_bounded("leader_speed")),
    "gap": _nullable(_bounded("gap")),
    # optional positions for the live page [m]; never used by the detector
    "x": _nullable(_bounded("x")),
    "y": _nullable(_bounded("y")),
    "pos": _nullable(_bounded("pos")),
}

SOURCE: dict[str, Any] = {
    "anyOf": [
        {"type": "string", "minLength": 1, "maxLength": SOURCE_MAX, "pattern": SOURCE_PATTERN},
        {"type": "null"},
    ],
    "description": "the producer that sends the batch (docs/service.md, 'Producers, runs and "
    f"agent ids'): 1-{SOURCE_MAX} letters, digits, '.', '_', '-', starting with a letter or "
    f"digit; '{EMBEDDED}' is the embedded scenario's. Absent or null: the unnamed stream. Its "
    "agents are answered as NAME:RUN:ID; a batch in which TAS_WINDOW__CLOCK_QUORUM of its "
    "agents go back in time starts the producer's next run",
}

OBSERVATIONS_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {
                "schema": {
                    "type": "object",
                    "required": ["observations"],
                    "properties": {
                        "source": SOURCE,
                        "observations": {
                            "type": "array",
                            "items": {
                                "type": "object",
                                "description": "an observation (CONTRACT.md section 1); "
                                "leader_speed and gap are null exactly when leader_id is; "
                                "a value outside a field's minimum/maximum is a 422 naming "
                                "the field",
                                "required": ["agent_id", "t", "speed", "lane"],
                                "properties": OBSERVATION_PROPERTIES,
                                "additionalProperties": False,
                            },
                        },
                    },
                }
            }
        },
    }
}


def responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries of the documented error codes."""
    known: dict[int, tuple[type[BaseModel], str]] = {
        401: (Message, "TAS_API_TOKEN is set and the bearer token is missing or wrong"),
        404: (Message, "the agent is not in the last solve"),
        413: (ErrorList, "body larger than TAS_MAX_BODY_BYTES"),
        422: (ErrorList, "invalid body or parameter, named in detail[].loc"),
        503: (Message, "no solve has completed yet"),
    }
    return {c: {"model": known[c][0], "description": known[c][1]} for c in codes}
