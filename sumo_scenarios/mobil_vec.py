"""MOBIL decisions for a whole snapshot at once, vectorised with numpy.

The same model as ``sumo_scenarios.mobil.decide`` (the readable reference, see its docstring for
the equations), computed for all N cars and both neighbour lanes in array operations; the tests
check that both give the same decisions on random snapshots. The simulation uses this one: the
Python reference costs a few milliseconds per decision round, most of a simulated second.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sumo_scenarios.mobil import Car, LaneChange, MobilParams

F = NDArray[np.float64]
I = NDArray[np.int64]  # noqa: E741 (a type alias)


@dataclass(frozen=True)
class _Arrays:
    """Per-car columns, shape (N,) each, in the input order."""

    lane: I
    x: F
    v: F
    v0: F
    length: F
    a: F
    b: F
    tau: F
    s0: F
    delta: F
    id_rank: I  # rank of the vehicle id among all ids (the reference's tie-break)


def _arrays(cars: Sequence[Car]) -> _Arrays:
    def col(get: Callable[[Car], float]) -> F:
        return np.array([get(c) for c in cars], dtype=np.float64)

    ids = [c.vehicle_id for c in cars]
    rank = np.empty(len(ids), dtype=np.int64)
    rank[sorted(range(len(ids)), key=ids.__getitem__)] = np.arange(len(ids))
    return _Arrays(
        lane=np.array([c.lane for c in cars], dtype=np.int64),
        x=col(lambda c: c.x_m),
        v=col(lambda c: c.speed_mps),
        v0=col(lambda c: c.desired_speed_mps),
        length=col(lambda c: c.length_m),
        a=col(lambda c: c.idm.accel_mps2),
        b=col(lambda c: c.idm.decel_mps2),
        tau=col(lambda c: c.idm.tau_s),
        s0=col(lambda c: c.idm.min_gap_m),
        delta=col(lambda c: c.idm.delta),
        id_rank=rank,
    )


class _Lanes:
    """Each lane's cars sorted by position (like ``mobil.Lanes``), for array look-ups."""

    def __init__(self, c: _Arrays) -> None:
        by_pos = np.lexsort((c.id_rank, c.x, c.lane))  # like the reference: (lane, x, id)
        self.c = c
        self.members = {int(ln): by_pos[c.lane[by_pos] == ln] for ln in np.unique(c.lane)}
        n = c.x.size
        self.own_lead = np.full(n, -1, dtype=np.int64)
        self.own_foll = np.full(n, -1, dtype=np.int64)
        for m in self.members.values():
            if m.size > 1:  # in its own lane a car's neighbours are the next and previous car
                self.own_lead[m] = np.roll(m, -1)
                self.own_foll[m] = np.roll(m, 1)

    def around(self, target: I) -> tuple[I, I]:
        """Leader and follower (-1: none) of car k at its position in lane ``target[k]`` (a lane
        other than its own). Shapes (N,)."""
        c = self.c
        lead = np.full(c.x.size, -1, dtype=np.int64)
        foll = np.full(c.x.size, -1, dtype=np.int64)
        for ln, m in self.members.items():
            k = np.flatnonzero(target == ln)
            if k.size:
                i = np.searchsorted(c.x[m], c.x[k], side="right")
                lead[k] = m[i % m.size]
                foll[k] = m[(i - 1) % m.size]
        return lead, foll


def _behind(c: _Arrays, f: I, leader: I, ring: float) -> F:
    """IDM acceleration of car f[k] behind car leader[k]: 0 where f is -1, free road where the
    leader is -1 or f itself. Shapes (K,)."""
    ok = f >= 0
    fi, li = np.where(ok, f, 0), np.where(leader >= 0, leader, 0)
    has = (leader >= 0) & (leader != f)
    v, v0 = c.v[fi], c.v0[fi]
    free = 1.0 - np.power(v / v0, c.delta[fi])
    gap = np.mod(c.x[li] - c.length[li] - c.x[fi], ring)
    s_star = c.s0[fi] + np.maximum(
        0.0, v * c.tau[fi] + v * (v - c.v[li]) / (2.0 * np.sqrt(c.a[fi] * c.b[fi]))
    )
    ratio = s_star / np.maximum(gap, 1e-3)
    acc = c.a[fi] * (free - np.where(has, ratio * ratio, 0.0))
    return np.where(ok, acc, 0.0)


def _incentives(c: _Arrays, lanes: _Lanes, m: Mapping[str, F], target: I, ring: float) -> F:
    """MOBIL incentive minus threshold and bias of every car towards ``target`` (N,); -inf
    where the change is unsafe. All six accelerations in one array pass."""
    n = c.x.size
    ego = np.arange(n, dtype=np.int64)
    ol, of = lanes.own_lead, lanes.own_foll
    nl, nf = lanes.around(target)
    lim = ring - c.length
    nl_ok = (nl < 0) | (np.mod(c.x[nl] - c.length[nl] - c.x, ring) <= lim - c.length[nl])
    nf_ok = (nf < 0) | (np.mod(c.x - c.length - c.x[nf], ring) <= lim - c.length[nf])
    followers = np.concatenate([nf, ego, ego, nf, of, of])
    leaders = np.concatenate([ego, ol, nl, nl, ego, ol])
    a_n_new, a_c, a_c_new, a_n, a_o, a_o_new = _behind(c, followers, leaders, ring).reshape(6, n)
    safe = nl_ok & nf_ok & ((nf < 0) | (a_n_new >= -m["b_safe"]))
    gain = (a_c_new - a_c) + m["p"] * ((a_n_new - a_n) + (a_o_new - a_o))
    bias = np.where(target > c.lane, m["bias"], -m["bias"])
    return np.where(safe, gain - m["threshold"] - bias, -np.inf)


def decide_vec(
    cars: Sequence[Car], mobil: Mapping[str, MobilParams], n_lanes: int, ring_length_m: float
) -> list[LaneChange]:
    """``mobil.decide`` for a whole snapshot in array operations (same decisions, same order)."""
    if not cars:
        return []
    c = _arrays(cars)
    lanes = _Lanes(c)
    params = [mobil[car.vehicle_id] for car in cars]
    m = {
        "p": np.array([q.politeness for q in params]),
        "threshold": np.array([q.threshold_mps2 for q in params]),
        "b_safe": np.array([q.b_safe_mps2 for q in params]),
        "bias": np.array([q.bias_right_mps2 for q in params]),
    }
    left, right = c.lane + 1, c.lane - 1
    # a car in the leftmost (rightmost) lane gets a dummy target, masked out below
    inc_l = _incentives(c, lanes, m, np.where(left < n_lanes, left, right), ring_length_m)
    inc_r = _incentives(c, lanes, m, np.where(right >= 0, right, left), ring_length_m)
    inc_l = np.where(left < n_lanes, inc_l, -np.inf)
    inc_r = np.where(right >= 0, inc_r, -np.inf)
    changes = []
    for k in np.flatnonzero((inc_l > 0) | (inc_r > 0)).tolist():
        car = cars[k]
        if inc_l[k] > 0 and inc_l[k] >= inc_r[k]:  # the reference tries left first
            changes.append(LaneChange(car.vehicle_id, car.lane, car.lane + 1, float(inc_l[k])))
        else:
            changes.append(LaneChange(car.vehicle_id, car.lane, car.lane - 1, float(inc_r[k])))
    return changes
