"""From follower-leader samples to the MDP's states and actions (the paper's case study B).

State (27 by default): ego speed x relative speed x gap, each cut into three bins by two
thresholds. Bins are left-closed: with cuts (27, 31), a speed of exactly 27 m/s falls in the
middle bin and exactly 31 m/s in the top bin (``np.digitize(x, cuts, right=False)``).
A sample with no leader has its relative speed in the middle bin and its gap in the top bin.

State index: ``s = 9 * i_v + 3 * i_dv + i_gap`` (for three bins each; in general the
mixed-radix number with i_gap varying fastest).

Action (6 by default): lane part {keep, change} x acceleration part {decel, keep, accel}, with
the acceleration cut at (-0.5, +0.5) m/s^2 the same left-closed way. Index
``a = n_accel_bins * lane_change + i_accel``; so a = 0..2 keep the lane, 3..5 change it.

State labels read ``v<27|dv-4..4|gap50..100``: one part per dimension joined by ``|``; a part is
``<lo`` (below the first cut), ``lo..hi`` (between two cuts, left-closed) or ``>=hi``.
Action labels read ``keep/decel``, ``change/accel``.

Gap mode (optional, ``gap_mode="headway"``): the third dimension is the time headway
gap / speed [s] cut at ``headway_cuts_s`` instead of the distance gap cut at ``gap_cuts_m``
(speed floored at 0.1 m/s); labels then read ``thw<1``. No leader: top bin, as for the gap.
The default ``gap_mode="distance"`` is the paper's design and ignores ``headway_cuts_s``.

Transitions: consecutive samples (k, k+1) of one agent with ``0 < t[k+1] - t[k] <= max_step_s``
give one transition (s_k, a_k, s_{k+1}). The lane part of a_k is "change" when lane[k+1] differs
from lane[k]; the acceleration part uses accel[k], or, when accel is missing (NaN), the forward
difference (speed[k+1] - speed[k]) / (t[k+1] - t[k]). A step longer than ``max_step_s`` splits
the trajectory: no transition crosses the hole.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _bin_labels(prefix: str, cuts: tuple[float, ...]) -> list[str]:
    """Labels of the len(cuts)+1 left-closed bins of one dimension."""

    def fmt(x: float) -> str:
        return f"{x:g}"

    labels = [f"{prefix}<{fmt(cuts[0])}"]
    labels += [f"{prefix}{fmt(lo)}..{fmt(hi)}" for lo, hi in zip(cuts[:-1], cuts[1:], strict=True)]
    labels.append(f"{prefix}>={fmt(cuts[-1])}")
    return labels


@dataclass(frozen=True)
class Discretization:
    """Thresholds that map samples to MDP states and actions; defaults are the paper's."""

    speed_cuts_mps: tuple[float, ...] = (27.0, 31.0)
    dv_cuts_mps: tuple[float, ...] = (-4.0, 4.0)  # leader_speed - speed
    gap_cuts_m: tuple[float, ...] = (50.0, 100.0)
    accel_cuts_mps2: tuple[float, ...] = (-0.5, 0.5)
    max_step_s: float = 2.0  # a longer time step between samples splits the trajectory
    gap_mode: str = "distance"  # "distance": gap [m] by gap_cuts_m; "headway": gap/speed [s]
    headway_cuts_s: tuple[float, ...] = (1.0, 2.0)  # used only with gap_mode="headway"
    _shape: tuple[int, int, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.gap_mode not in ("distance", "headway"):
            raise ValueError('gap_mode must be "distance" or "headway"')
        names = ("speed_cuts_mps", "dv_cuts_mps", "gap_cuts_m", "accel_cuts_mps2", "headway_cuts_s")
        for name in names:
            cuts = tuple(float(c) for c in getattr(self, name))
            # speed alone may have no cut: one speed bin, the dimension left out of the labels
            empty_ok = name == "speed_cuts_mps"
            if (len(cuts) < 1 and not empty_ok) or any(
                b <= a for a, b in zip(cuts[:-1], cuts[1:], strict=True)
            ):
                raise ValueError(f"{name} must be a non-empty strictly increasing tuple")
            object.__setattr__(self, name, cuts)
        if not self.max_step_s > 0:
            raise ValueError("max_step_s must be > 0")
        shape = (len(self.speed_cuts_mps) + 1, len(self.dv_cuts_mps) + 1, len(self.gap_cuts) + 1)
        object.__setattr__(self, "_shape", shape)

    @property
    def gap_cuts(self) -> tuple[float, ...]:
        """The cuts of the third state dimension: the gap [m], or the time headway [s]."""
        return self.headway_cuts_s if self.gap_mode == "headway" else self.gap_cuts_m

    @property
    def shape(self) -> tuple[int, int, int]:
        """Bins per dimension: (speed, relative speed, gap or headway)."""
        return self._shape

    @property
    def n_states(self) -> int:
        """n = |S|."""
        a, b, c = self._shape
        return a * b * c

    @property
    def n_accel_bins(self) -> int:
        return len(self.accel_cuts_mps2) + 1

    @property
    def n_actions(self) -> int:
        """m = |A| = 2 lane parts x acceleration bins."""
        return 2 * self.n_accel_bins

    def gap_bin_labels(self) -> list[str]:
        """Labels of the gap (or headway) bins, e.g. ``thw1..1.5``."""
        return _bin_labels("thw" if self.gap_mode == "headway" else "gap", self.gap_cuts)

    def accel_bin_labels(self) -> list[str]:
        """Labels of the acceleration bins: decel/keep/accel for three, ``a0``... otherwise."""
        if self.n_accel_bins == 3:
            return ["decel", "keep", "accel"]
        return [f"a{k}" for k in range(self.n_accel_bins)]

    def state_labels(self) -> list[str]:
        """Human-readable label of every state, in state-index order."""
        lv = _bin_labels("v", self.speed_cuts_mps) if self.speed_cuts_mps else [""]
        ldv = _bin_labels("dv", self.dv_cuts_mps)
        lg = self.gap_bin_labels()
        return [f"{a}|{b}|{c}".lstrip("|") for a in lv for b in ldv for c in lg]

    def action_labels(self) -> list[str]:
        """Label of every action, in action-index order."""
        acc = self.accel_bin_labels()
        return [f"{lane}/{a}" for lane in ("keep", "change") for a in acc]

    def states(
        self, speed_mps: FloatArray, leader_speed_mps: FloatArray, gap_m: FloatArray
    ) -> IntArray:
        """State index of each sample; NaN leader speed or gap means "no leader". Shapes (T,)."""
        speed = np.asarray(speed_mps, dtype=np.float64)
        lead = np.asarray(leader_speed_mps, dtype=np.float64)
        gap = np.asarray(gap_m, dtype=np.float64)
        no_leader = np.isnan(lead) | np.isnan(gap)
        i_v = np.digitize(speed, self.speed_cuts_mps)
        dv = np.where(no_leader, 0.0, lead - speed)
        i_dv = np.digitize(dv, self.dv_cuts_mps)
        i_dv = np.where(no_leader, np.digitize(0.0, self.dv_cuts_mps), i_dv)
        g = np.nan_to_num(gap)
        if self.gap_mode == "headway":
            g = g / np.maximum(np.nan_to_num(speed), 0.1)
        cuts = self.gap_cuts
        i_gap = np.where(no_leader, len(cuts), np.digitize(g, cuts))
        _, n_dv, n_gap = self._shape
        index: IntArray = (i_v * (n_dv * n_gap) + i_dv * n_gap + i_gap).astype(np.int64)
        return index

    def actions(self, accel_mps2: FloatArray, lane_change: NDArray[np.bool_]) -> IntArray:
        """Action index of each sample. Shapes (T,)."""
        i_acc = np.digitize(np.asarray(accel_mps2, dtype=np.float64), self.accel_cuts_mps2)
        return (np.asarray(lane_change, dtype=np.int64) * self.n_accel_bins + i_acc).astype(
            np.int64
        )

    def transitions(
        self,
        t_s: FloatArray,
        speed_mps: FloatArray,
        accel_mps2: FloatArray,
        lane: IntArray,
        leader_speed_mps: FloatArray,
        gap_m: FloatArray,
    ) -> tuple[IntArray, IntArray, IntArray]:
        """Transitions (s, a, s2) of one agent's time-ordered samples; shapes (T,) in, (K,) out.

        ``accel_mps2`` may hold NaN where the sample carried no acceleration.
        """
        t = np.asarray(t_s, dtype=np.float64)
        if t.size < 2:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty, empty
        dt = np.diff(t)
        if np.any(dt <= 0):
            raise ValueError("sample times must be strictly increasing")
        s_all = self.states(speed_mps, leader_speed_mps, gap_m)
        speed = np.asarray(speed_mps, dtype=np.float64)
        acc = np.asarray(accel_mps2, dtype=np.float64)[:-1]
        acc = np.where(np.isnan(acc), np.diff(speed) / dt, acc)
        lanes = np.asarray(lane, dtype=np.int64)
        a_all = self.actions(acc, lanes[1:] != lanes[:-1])
        keep = dt <= self.max_step_s
        return s_all[:-1][keep], a_all[keep], s_all[1:][keep]


def count_transitions(
    s: IntArray, a: IntArray, s2: IntArray, n_states: int, n_actions: int
) -> NDArray[np.int64]:
    """D[s, a, s2]: how often each transition occurs. Shape (n, m, n)."""
    flat = (np.asarray(s) * n_actions + np.asarray(a)) * n_states + np.asarray(s2)
    counts = np.bincount(flat, minlength=n_states * n_actions * n_states)
    return counts.reshape(n_states, n_actions, n_states).astype(np.int64)


def count_actions(s: IntArray, a: IntArray, n_states: int, n_actions: int) -> NDArray[np.int64]:
    """Q[s, a]: times the agent took action a in state s (the paper's Q_s^(i)(a)). Shape (n, m)."""
    flat = np.asarray(s) * n_actions + np.asarray(a)
    return (
        np.bincount(flat, minlength=n_states * n_actions)
        .reshape(n_states, n_actions)
        .astype(np.int64)
    )
