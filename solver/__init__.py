"""solver: the joint outlier-robust inverse reinforcement learning program and its MDP tools.

Importing this package does not import highspy; the first ``JointIRLDetector.fit`` does.
"""

from __future__ import annotations

from solver.detector import PAPER, JointIRLDetector
from solver.formulation import Formulation
from solver.mdp import (
    MDPModel,
    dwelling_regret,
    estimate_transition_model,
    optimal_value,
    policy_evaluation,
    policy_from_counts,
    policy_iteration,
)
from solver.result import SolveFailedError, SolveInfo
from solver.thresholds import Contamination

__all__ = [
    "PAPER",
    "Contamination",
    "Formulation",
    "JointIRLDetector",
    "MDPModel",
    "SolveFailedError",
    "SolveInfo",
    "dwelling_regret",
    "estimate_transition_model",
    "optimal_value",
    "policy_evaluation",
    "policy_from_counts",
    "policy_iteration",
]
