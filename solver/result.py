"""What a solve reports: ``SolveInfo`` and the error raised when no usable solution exists."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

STATUSES: tuple[str, ...] = (
    "optimal",
    "time_limit",
    "iteration_limit",
    "infeasible",
    "unbounded",
    "infeasible_or_unbounded",
    "error",
)


@dataclass(frozen=True)
class SolveInfo:
    """Summary of one solve of the joint program.

    ``status`` is one of ``STATUSES``; ``seconds`` is the HiGHS run time [s] (assembly excluded,
    see ``assembly_seconds``); ``iterations`` counts simplex + interior-point + crossover
    iterations; ``warm_start`` is True when the solve started from a carried-over basis;
    ``method`` is "lp" (relaxation) or "milp"; ``agents`` the number of agents N.
    """

    status: str
    seconds: float
    iterations: int
    warm_start: bool
    method: str
    agents: int
    objective: float | None = None
    mip_gap: float | None = None
    solver: str = ""  # the HiGHS algorithm used: "simplex", "ipm", "mip"
    blocks: int = 0  # distinct agent blocks in the program (after merging)
    rows: int = 0
    cols: int = 0
    nonzeros: int = 0
    assembly_seconds: float = 0.0
    dropped_rows: int = 0  # uninformative optimality rows removed
    # the decomposition's account (solver.decompose; empty for a one-piece solve): where its
    # batches ran ("threads", "processes", "ray"), on how many nodes and CPUs, its rounds,
    # the time [s] in the master, in the subproblems and in transfer (shipping batches, the
    # point and the cuts: a placement's), and the batches sent again after a worker was lost
    backend: str = ""
    nodes: int = 0
    cpus: float = 0.0
    rounds: int = 0
    master_seconds: float = 0.0
    subproblem_seconds: float = 0.0
    transfer_seconds: float = 0.0
    retried_batches: int = 0
    subproblem_cpu_seconds: float = 0.0  # CPU [s] solving subproblems, wherever they ran
    master_cpu_seconds: float = 0.0
    # the fit's inputs and settings were those of the detector's last optimal fit: its answer
    # stands (nothing assembled or solved; ``JointIRLDetector.fit`` with ``warm_start``)
    cached: bool = False

    def to_dict(self) -> dict[str, Any]:
        """The contract's solve object (status, seconds, iterations, warm_start, method, agents)
        followed by the extra fields."""
        return asdict(self)


class SolveFailedError(RuntimeError):
    """HiGHS returned no usable primal solution; ``solve`` says what happened."""

    def __init__(self, message: str, solve: SolveInfo) -> None:
        super().__init__(message)
        self.solve = solve
