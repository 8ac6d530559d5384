"""solver: the joint outlier-robust inverse reinforcement learning program and its MDP tools."""

from __future__ import annotations

from solver.mdp import (
    MDPModel,
    estimate_transition_model,
    policy_evaluation,
    policy_from_counts,
    policy_iteration,
)

__all__ = [
    "MDPModel",
    "estimate_transition_model",
    "policy_evaluation",
    "policy_from_counts",
    "policy_iteration",
]
