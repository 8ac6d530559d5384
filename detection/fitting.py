"""One path from per-agent counts to a fitted detector, for `tas detect` and the service alike.

Both select the agents to score with ``detection.pipeline.scored_agents`` (the one rule), decide
the detector's keyword arguments with ``detector_kwargs`` and fit with ``fit_counts``: the same
observations give the same agents, rewards and flags offline and online. What differs is said
as what it is: the service's solve options (``SOLVE_OPTIONS``: warm start, the partial program,
its time limit and HiGHS method) change how the program is solved, not what it scores.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.pipeline import AgentData, policies_of
from solver.discretize import Discretization

# keyword arguments of solver.JointIRLDetector that say how the program is solved, not what it
# computes: the service passes these as its own (service.solving.solve.detector_kwargs)
SOLVE_OPTIONS = frozenset({"problem", "time_limit_s", "warm_start", "solver", "placement"})


def detector_kwargs(
    choices: Mapping[str, Any] | None = None,
    *,
    solve: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Keyword arguments of ``solver.JointIRLDetector`` (whose own defaults are the project's):
    the detection ``choices`` (gamma, lam, threshold, ...; ``{**solver.PAPER, ...}`` for the
    paper's configuration) updated by the ``solve`` options, whose keys must be
    ``SOLVE_OPTIONS`` (ValueError naming the others)."""
    other = sorted(set(solve or {}) - SOLVE_OPTIONS)
    if other:
        raise ValueError(f"solve options: {other} are not among {sorted(SOLVE_OPTIONS)}")
    return {**(choices or {}), **(solve or {})}


@dataclass(frozen=True)
class Detection:
    """A fitted detector and the agents it scored; ``visited`` has shape (N, n)."""

    agent_ids: list[str]
    visited: NDArray[np.bool_]
    n_transitions: NDArray[np.int64]  # (N,)
    state_labels: list[str]
    detector: Any  # solver.JointIRLDetector (or the service's ProcessDetector), fitted
    metric: str
    skipped: list[str]  # agents the selection rule left out, not scored
    counts: NDArray[np.int64]  # (N, n, m) action counts Q_i, rare states dropped
    P: NDArray[np.float64]  # (m, n, n) the transition model the detector was fitted on
    disc: Discretization  # the states' and actions' cuts
    rows: NDArray[np.intp]  # (N,) each scored agent's index among the agents counted

    def explanations(self) -> list[dict[str, Any]]:
        """Every agent's explanation (``detection.explain``), in agent order."""
        from detection.explain import explain_agents

        return explain_agents(self.detector, self.P, self.counts, self.disc)


def fit_counts(
    agents: AgentData,
    P: NDArray[np.float64],
    detector: Any,
    disc: Discretization,
    *,
    dwelling: NDArray[np.float64] | None = None,
) -> Detection:
    """Fit ``detector`` on the agents ``scored_agents`` selected: their policies and visited
    states (eq. 3) from the counts Q (N, n, m), with the counts and the discretisation (the
    regret and chi-square scores read them) and ``dwelling`` (n,) when known; P (m, n, n).
    Raises ValueError without agents; the detector's own errors (``SolveFailedError``) pass."""
    if not agents.agent_ids:
        raise ValueError("no agent to score")
    policies, visited = policies_of(agents.Q)  # (N, n) each
    detector.fit(P, policies, visited, counts=agents.Q, dwelling=dwelling, disc=disc)
    return Detection(
        agent_ids=list(agents.agent_ids),
        visited=visited,
        n_transitions=agents.n_transitions,
        state_labels=disc.state_labels(),
        detector=detector,
        metric=str(detector.metric_),
        skipped=list(agents.skipped),
        counts=agents.Q,
        P=P,
        disc=disc,
        rows=agents.rows,
    )
