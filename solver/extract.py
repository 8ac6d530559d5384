"""From the joint program's solution to every agent's reward, value, slack and distance.

The program has one block per set of agents with equal policies (``solver.layout``); here
each agent gets its block's answer, and agents without visits (block -1) get R_0 and zeros.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from solver.program import LinearProgram

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def extend_rewards(lp: LinearProgram, V: FloatArray, costs: FloatArray | None = None) -> FloatArray:
    """Full rewards (K, n) under which each block's pi_k is optimal on its visited states.

    The partial form constrains R_k only on S_k. Off S_k take the greedy action
    mu(s) = argmax_a (P^a V_k)(s) and R~_k = V_k - gamma P^mu~ V_k with mu~ = pi_k on S_k:
    then V_k is the value of mu~ under R~_k, and mu~ satisfies the optimality conditions
    everywhere (the margin rows on S_k, greediness off it), so policy iteration on R~_k
    returns pi_k on S_k when the margin is positive and the slack zero. Equal to R_k on S_k.
    With action costs (m,), R~_k = V_k - gamma P^mu~ V_k + c_mu~ and mu maximises
    gamma P^a V_k - c_a.
    """
    P, gamma = lp.P, lp.options.gamma
    c = np.zeros(P.shape[0]) if costs is None else costs
    q = np.einsum("asn,kn->ksa", P, V) - c[None, None, :] / gamma  # (K, n, m), Q - R(s)
    pi = np.where(lp.policies >= 0, lp.policies, np.argmax(q, axis=2))
    M = P[pi, np.arange(lp.layout.n)[None, :], :]  # (K, n, n)
    ext: FloatArray = V - gamma * np.einsum("ksn,kn->ks", M, V) + c[pi]
    return ext


@dataclass(frozen=True)
class Extracted:
    """The solution per agent (N agents, n states, m actions)."""

    r0: FloatArray  # (n,) R_0
    beta: FloatArray  # (n,) the margins beta_s
    rewards: FloatArray  # (N, n) R_i on the visited states, R_0 elsewhere
    extended_rewards: FloatArray  # (N, n) R_i completed off them (``extend_rewards``)
    values: FloatArray  # (N, n) V_i, NaN without visits
    slack: FloatArray  # (N,) margin slack in the margin rows' units (beta * slack_k)
    x: FloatArray  # (N,) the outlier indicators
    action_costs: FloatArray  # (m,) c_a, zeros without action costs
    distances: FloatArray  # (N,) d(R_0, R_i) in units of ``scale``, 0 without visits
    scale: float  # the distances' divisor: R_0's range on the visited states, or 1


def block_distances(
    lp: LinearProgram, r0: FloatArray, Rb: FloatArray, normalize: bool
) -> tuple[FloatArray, float]:
    """d(R_0, R_k) per block (K,) on its visited states H_k, and their divisor: R_0's range
    on the states anyone visited when ``normalize`` (the L1 distance then also averaged over
    the h_k states; solver.formulation, item 4), else 1. Rb (K, n) the blocks' rewards."""
    ent = lp.layout.entries
    diff = np.zeros(Rb.shape)
    diff[ent.block, ent.state] = np.abs(Rb[ent.block, ent.state] - r0[ent.state])
    union = np.zeros(r0.size, dtype=bool)
    union[ent.state] = True
    scale = float(np.ptp(r0[union])) if normalize else 1.0
    scale = scale if scale > 1e-12 else 1.0
    if lp.options.distance == "l1":
        raw = diff.sum(axis=1) / (ent.counts if normalize else 1.0)
    else:
        raw = diff.max(axis=1)
    d: FloatArray = raw / scale
    return d, scale


def extract(
    lp: LinearProgram, values: FloatArray, block_of: IntArray, normalize: bool
) -> Extracted:
    """Every agent's part of the solution ``values``; block_of (N,) each agent's block."""
    lay = lp.layout
    r0 = values[lay.slice("R0")].copy()
    Rb = np.broadcast_to(r0, (lay.K, lay.n)).copy()  # (K, n), R_0 off the visited states
    Rb[lay.entries.block, lay.entries.state] = values[lay.slice("R")]
    V = values[lay.slice("V")].reshape(lay.K, lay.n)
    costs = values[lay.slice("c")].copy() if lay.n_costs else np.zeros(lp.P.shape[0])
    d, scale = block_distances(lp, r0, Rb, normalize)
    active = block_of >= 0
    b = np.where(active, block_of, 0)
    slack_abs = lp.options.beta * np.maximum(values[lay.slice("slack")], 0.0)  # margin units
    return Extracted(
        r0=r0,
        beta=values[lay.slice("beta")].copy(),
        rewards=np.where(active[:, None], Rb[b], r0[None, :]),
        extended_rewards=np.where(active[:, None], extend_rewards(lp, V, costs)[b], r0[None, :]),
        values=np.where(active[:, None], V[b], np.nan),
        slack=np.where(active, slack_abs[b], 0.0),
        x=np.where(active, values[lay.slice("x")][b], 0.0),
        action_costs=costs,
        distances=np.where(active, d[b], 0.0),
        scale=scale,
    )
