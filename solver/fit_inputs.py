"""The checked inputs of ``JointIRLDetector.fit``: every array validated once, errors naming it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from solver.discretize import Discretization
from solver.mdp import check_transition_model

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class FitInputs:
    """What ``fit`` works on, for N agents, n states and m actions."""

    P: FloatArray  # (m, n, n) P[a, s, s2]
    pi: IntArray  # (N, n) the agents' policies, -1 off the visited states
    w: FloatArray  # (N,) sample weights > 0
    q: FloatArray | None  # (N, n, m) samples per agent, state and action
    dwelling: FloatArray | None  # (n,) the given majority dwelling, summing to 1
    disc: Discretization | None  # the cuts the counts were made on

    @property
    def visited(self) -> BoolArray:
        """H_i as a mask (N, n): the states each agent visited."""
        vis: BoolArray = self.pi >= 0
        return vis

    @property
    def active(self) -> BoolArray:
        """(N,) the agents that visited any state (the others carry no information)."""
        act: BoolArray = np.any(self.visited, axis=1)
        return act

    @property
    def occupancy(self) -> FloatArray | None:
        """(N, n) samples per agent and state (the counts summed over the actions)."""
        return None if self.q is None else self.q.sum(axis=2)


def validate_inputs(
    P: FloatArray,
    policies: IntArray,
    visited: BoolArray | None,
    sample_weight: FloatArray | None,
) -> tuple[FloatArray, IntArray, FloatArray]:
    """Checked (P (m, n, n), policies (N, n) with -1 off the visited states, weights (N,))."""
    P = np.asarray(P, dtype=np.float64)
    check_transition_model(P)
    m, n, _ = P.shape
    pi = np.asarray(policies)
    if pi.ndim != 2 or pi.shape[1] != n:
        raise ValueError(f"policies: expected shape (N, {n}), got {pi.shape}")
    if pi.shape[0] == 0:
        raise ValueError("policies: no agents")
    if not np.issubdtype(pi.dtype, np.integer):
        raise ValueError(f"policies: expected integer actions, got dtype {pi.dtype}")
    pi = pi.astype(np.int64)
    if np.any((pi < -1) | (pi >= m)):
        i, s = np.argwhere((pi < -1) | (pi >= m))[0]
        raise ValueError(f"policies: agent {i} state {s} has action {pi[i, s]} outside [-1, {m})")
    vis = pi >= 0 if visited is None else np.asarray(visited, dtype=bool)
    if vis.shape != pi.shape:
        raise ValueError(f"visited: expected shape {pi.shape}, got {vis.shape}")
    if np.any(vis & (pi < 0)):
        i, s = np.argwhere(vis & (pi < 0))[0]
        raise ValueError(f"policies: agent {i} visited state {s} but has no action there (-1)")
    pi = np.where(vis, pi, -1)
    w = np.ones(pi.shape[0]) if sample_weight is None else np.asarray(sample_weight, float)
    if w.shape != (pi.shape[0],) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValueError(f"sample_weight: expected {pi.shape[0]} finite values > 0")
    return P, pi, w


def _counts(counts: FloatArray | IntArray, shape: tuple[int, int, int]) -> FloatArray:
    q = np.asarray(counts, dtype=np.float64)
    if q.shape != shape or not np.all(np.isfinite(q)) or np.any(q < 0):
        raise ValueError(f"counts: expected shape {shape} with finite values >= 0")
    return q


def _dwelling(dwelling: FloatArray, n: int) -> FloatArray:
    ref = np.asarray(dwelling, dtype=np.float64)
    ok = ref.shape == (n,) and bool(np.all(np.isfinite(ref)) and np.all(ref >= 0))
    if not ok or ref.sum() <= 0:
        raise ValueError(f"dwelling: expected {n} finite shares >= 0 with a positive sum")
    out: FloatArray = ref / ref.sum()
    return out


def fit_inputs(
    P: FloatArray,
    policies: IntArray,
    visited: BoolArray | None,
    sample_weight: FloatArray | None,
    counts: FloatArray | IntArray | None,
    dwelling: FloatArray | None,
    disc: Discretization | None,
) -> FitInputs:
    """Every input of ``fit`` checked (``validate_inputs``, then counts, disc and dwelling);
    raises ValueError naming the first one that is wrong, or "policies" when nobody visited
    any state. What the detector's settings need of them is checked by the detector."""
    P, pi, w = validate_inputs(P, policies, visited, sample_weight)
    (N, n), m = pi.shape, P.shape[0]
    q = None if counts is None else _counts(counts, (N, n, m))
    if disc is not None and (disc.n_states, disc.n_actions) != (n, m):
        raise ValueError(
            f"disc: has {disc.n_states} states and {disc.n_actions} actions, the model {n} and {m}"
        )
    ref = None if dwelling is None else _dwelling(dwelling, n)
    if not np.any(pi >= 0):
        raise ValueError("policies: no agent visited any state")
    return FitInputs(P, pi, w, q, ref, disc)


@dataclass(frozen=True)
class Blocks:
    """The program's agent blocks: agents with equal policies share one when merged."""

    pi: IntArray  # (K, n) each block's policy, -1 off its visited states
    weights: FloatArray  # (K,) w_k, the summed sample weights of its agents
    block_of: IntArray  # (N,) each agent's block, -1 for agents without visits


def agent_blocks(data: FitInputs, merge: bool) -> Blocks:
    """The agents with visits as blocks: one per distinct policy when ``merge`` (weighted by
    its agents' summed weights; the same optimum), else one per agent."""
    act = np.flatnonzero(data.active)
    if merge:
        pi, inverse = np.unique(data.pi[act], axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        weights = np.bincount(inverse, weights=data.w[act]).astype(np.float64)
    else:
        pi, inverse, weights = data.pi[act], np.arange(act.size), data.w[act]
    block_of = np.full(data.pi.shape[0], -1, dtype=np.int64)
    block_of[act] = inverse
    return Blocks(pi, weights, block_of)
