"""Why an agent scores what it scores: the states behind its score, in words with units.

Per-state contribution (exact). The default score is the dwelling regret under R_0
(``solver.mdp.dwelling_regret``, divided by R_0's range ``score_scale_``):

    regret_i = sum_s c_i(s),   c_i(s) = d_i(s) ((1 - gamma) V*(s) - R_0(s)) / range

with d_i(s) the agent's share of samples in s and V* the optimal value of R_0 minus the action
costs; the score is max(regret_i, 0). So the contributions c_i(s) sum to the agent's signed
regret (``regret_``), and to its score whenever that is positive; a contribution is negative
where P says a state cannot be held that the agent holds. For the paper's distances
(``--score distance``) the contribution is |R_i(s) - R_0(s)| / range on the visited states,
divided by their number for "l1" (the contributions then sum to the score) and not for "linf"
(their maximum is the score).

States and actions are worded from the ``Discretization`` cuts, so the words follow the cuts.
"The majority" of an agent is every unflagged agent but itself (every other agent when none is
unflagged): its share of a state is their mean share, its action there their most frequent one.

Explanation shape (JSON-able; the live page and ``tas detect --json`` read it):
``{"summary": str, "metric": str, "score": float, "states": [{"state": label, "text": str,
"share": float, "majority_share": float, "contribution": float, "action": label,
"majority_action": label or "none", "state_index": int, "action_text": str,
"majority_action_text": str}]}``; shares are fractions of samples in [0, 1].
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from solver.discretize import Discretization
from solver.mdp import optimal_value

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

TOP_STATES = 3  # states listed for an agent with a positive score
TOP_PLAIN = 2  # states listed (by time share) for an agent whose states add nothing
NO_ACTION = "none"  # majority_action where no other driver was seen


def score_contributions(det: Any, P: FloatArray, occupancy: FloatArray) -> FloatArray:
    """Per agent and state, the contribution to the score of a fitted ``JointIRLDetector``
    (module docstring); P (m, n, n), occupancy (N, n) samples per agent and state -> (N, n)."""
    occ = np.asarray(occupancy, dtype=np.float64)
    active = (np.asarray(det.block_of_) >= 0)[:, None]
    r0 = np.asarray(det.r0_, dtype=np.float64)
    scale = float(det.score_scale_)
    if det.score == "regret":
        V = optimal_value(P, r0, float(det.gamma), np.asarray(det.action_costs_))
        gap = (1.0 - float(det.gamma)) * V - r0  # (n,) per-step reward forgone by staying in s
        tot = occ.sum(axis=1, keepdims=True)
        share = occ / np.maximum(tot, 1e-300)
        out: FloatArray = np.where(active, share * gap[None, :] / scale, 0.0)
        return out
    diff = np.abs(np.asarray(det.rewards_, dtype=np.float64) - r0[None, :]) / scale  # 0 unvisited
    if det.distance_ == "l1" and det.normalize:
        diff = diff / np.maximum((occ > 0).sum(axis=1, keepdims=True), 1)
    res: FloatArray = np.where(active, diff, 0.0)
    return res


# ---- words ---------------------------------------------------------------------------------


def _g(x: float) -> str:
    return f"{x:g}"


def bin_ranges(cuts: tuple[float, ...], unit: str) -> list[tuple[str, float, float]]:
    """(range text, lo, hi) of every left-closed bin of ``cuts``."""
    inf = float("inf")
    edges = [-inf, *cuts, inf]
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        if lo == -inf:
            text = f"under {_g(hi)} {unit}"
        elif hi == inf:
            text = f"{_g(lo)} {unit} or more"
        else:  # "50-100 m", but "-4 to 4 m/s"
            text = f"{_g(lo)}{' to ' if lo < 0 else '-'}{_g(hi)} {unit}"
        out.append((text, lo, hi))
    return out


def _dv_words(lo: float, hi: float) -> str:
    """Relative speed (leader - ego) in [lo, hi) [m/s], as a driver would say it."""
    inf = float("inf")
    if lo == -inf:
        return (
            f"closing on its leader by over {_g(-hi)} m/s"
            if hi <= 0
            else (f"relative speed under {hi:+g} m/s")
        )
    if hi == inf:
        return (
            f"its leader pulling away by {_g(lo)} m/s or more"
            if lo >= 0
            else (f"relative speed {lo:+g} m/s or more")
        )
    if lo < 0 < hi and lo == -hi:
        return f"within {_g(hi)} m/s of its leader's speed"
    if lo >= 0:
        return f"its leader pulling away by {_g(lo)}-{_g(hi)} m/s"
    if hi <= 0:
        return f"closing on its leader by {_g(-hi)}-{_g(-lo)} m/s"
    return f"its leader between {_g(-lo)} m/s slower and {_g(hi)} m/s faster"


def state_parts(disc: Discretization, s: int) -> tuple[int, int, int]:
    """(speed bin, relative-speed bin, gap bin) of state ``s`` (solver.discretize's order)."""
    n_dv = len(disc.dv_cuts_mps) + 1
    n_gap = len(gap_cuts_of(disc)) + 1
    return s // (n_dv * n_gap), (s // n_gap) % n_dv, s % n_gap


def gap_cuts_of(disc: Discretization) -> tuple[float, ...]:
    """The cuts of the third state dimension: the gap [m], or the time headway [s]."""
    return disc.headway_cuts_s if disc.gap_mode == "headway" else disc.gap_cuts_m


def speed_words(disc: Discretization, i_v: int) -> str:
    text, lo, hi = bin_ranges(disc.speed_cuts_mps, "m/s")[i_v]
    return f"at speeds {text}" if lo == -np.inf else f"at {text}"


def gap_words(disc: Discretization, i_gap: int) -> str:
    """The gap bin in words; the top bin also holds the samples without a leader."""
    headway = disc.gap_mode == "headway"
    bins = bin_ranges(gap_cuts_of(disc), "s" if headway else "m")
    text, lo, hi = bins[i_gap]
    what = "a time headway" if headway else "a gap"
    words = f"{what} {text}" if lo == -np.inf else f"{what} of {text}"
    return words + (" (or no leader)" if i_gap == len(bins) - 1 else "")


def state_words(disc: Discretization, s: int) -> str:
    """E.g. "a gap of 100 m or more (or no leader) at 27-31 m/s, within 4 m/s of its
    leader's speed"."""
    i_v, i_dv, i_gap = state_parts(disc, s)
    _, lo, hi = bin_ranges(disc.dv_cuts_mps, "m/s")[i_dv]
    return f"{gap_words(disc, i_gap)} {speed_words(disc, i_v)}, {_dv_words(lo, hi)}"


def action_words(disc: Discretization, a: int, *, plural: bool = False) -> str:
    """E.g. "holds its speed (-0.5 to +0.5 m/s²) and keeps its lane"; ``plural``: "hold their
    speed ... keep their lane" (for "most drivers")."""
    lane_change, i_acc = divmod(a, disc.n_accel_bins)
    _, lo, hi = bin_ranges(disc.accel_cuts_mps2, "m/s²")[i_acc]
    if hi <= 0:
        verb = "brake" if plural else "brakes"
    elif lo >= 0:
        verb = "speed up" if plural else "speeds up"
    else:
        verb = "hold their speed" if plural else "holds its speed"
    if lo == -np.inf:
        rng = f"under {hi:+g} m/s²"
    elif hi == np.inf:
        rng = f"{lo:+g} m/s² or more"
    else:
        rng = f"{lo:+g} to {hi:+g} m/s²"
    if lane_change:
        lane = "change lane" if plural else "changes lane"
    else:
        lane = "keep their lane" if plural else "keeps its lane"
    return f"{verb} ({rng}) and {lane}"


def _pct(x: float) -> str:
    return "under 1 %" if 0 < x < 0.005 else f"{100.0 * x:.0f} %"


def _metric_words(metric: str) -> str:
    return "dwelling regret" if metric == "dwelling_regret" else "distance to R_0"


def _majority_gap(disc: Discretization, maj_share: FloatArray, i_v: int) -> int | None:
    """The gap bin where the majority spends most of its time at speed bin ``i_v``."""
    n_dv, n_gap = len(disc.dv_cuts_mps) + 1, len(gap_cuts_of(disc)) + 1
    at_speed = maj_share.reshape(-1, n_dv, n_gap)[i_v].sum(axis=0)  # (n_gap,)
    return int(np.argmax(at_speed)) if at_speed.sum() > 0 else None


def _state_entry(
    disc: Discretization,
    s: int,
    contribution: float,
    share: FloatArray,  # (n,) the agent's shares
    maj_share: FloatArray,  # (n,) the majority's mean shares
    q: IntArray,  # (m,) the agent's action counts in s
    maj_q: IntArray,  # (m,) the majority's pooled action counts in s
) -> dict[str, Any]:
    labels, actions = disc.state_labels(), disc.action_labels()
    a = int(np.argmax(q))
    maj_a = int(np.argmax(maj_q)) if maj_q.sum() > 0 else -1
    text = f"keeps {state_words(disc, s)}"
    i_v, _, i_gap = state_parts(disc, s)
    g = _majority_gap(disc, maj_share, i_v)
    if g is not None and g != i_gap:
        text += f", where most drivers at that speed keep {gap_words(disc, g)}"
    text += f"; {_pct(float(share[s]))} of its time (most drivers: {_pct(float(maj_share[s]))})"
    mine = action_words(disc, a)
    if maj_a < 0:
        text += f"; there it {mine}, where no other driver is seen"
    elif maj_a == a:
        text += f"; there it {mine}, as most drivers do"
    else:
        text += f"; there it {mine} where most drivers {action_words(disc, maj_a, plural=True)}"
    return {
        "state": labels[s],
        "text": text,
        "share": round(float(share[s]), 6),
        "majority_share": round(float(maj_share[s]), 6),
        "contribution": round(contribution, 12),
        "action": actions[a],
        "majority_action": actions[maj_a] if maj_a >= 0 else NO_ACTION,
        "state_index": s,
        "action_text": mine,
        "majority_action_text": "" if maj_a < 0 else action_words(disc, maj_a, plural=True),
    }


def _summary(
    metric: str, score: float, thr: float, flagged: bool, top: dict[str, Any] | None,
    contrib: FloatArray, dwell: dict[str, Any] | None,
) -> str:  # fmt: skip
    """One sentence: flagged or not, the score against the threshold, and the state that adds
    most (flagged, or over the threshold) or where the agent spends most time (otherwise)."""
    what = f"{_metric_words(metric)} {score:.3g}"
    if top is None or dwell is None:
        return f"Not scored: no state visited often enough ({what})."

    def doing(e: dict[str, Any]) -> str:
        return str(e["text"]).split(";")[0].removeprefix("keeps ")

    if not flagged and score <= thr:
        return (
            f"Drives like the majority: {what}, under the threshold {thr:.3g}; most of its time "
            f"({_pct(dwell['share'])}) it keeps {doing(dwell)}."
        )
    pos = float(contrib[contrib > 0].sum())
    part = "most of it"
    if pos > 0 and top["contribution"] > 0:
        of = "it" if np.all(contrib >= 0) else "what adds to it (other states take some back)"
        part = f"{_pct(top['contribution'] / pos)} of {of}"
    head = "Flagged" if flagged else "Not flagged yet"  # the service's flag holds over solves
    return (
        f"{head}: {what} over the threshold {thr:.3g}; {part} from keeping {doing(top)} "
        f"({_pct(top['share'])} of its time)."
    )


def explain_agents(
    det: Any,
    P: FloatArray,
    counts: IntArray,
    disc: Discretization,
    *,
    flagged: NDArray[np.bool_] | None = None,
    threshold: float | None = None,
    top: int = TOP_STATES,
) -> list[dict[str, Any]]:
    """One explanation per agent of a fitted ``JointIRLDetector`` (module docstring).

    P (m, n, n) the model it was fitted on; counts (N, n, m) the action counts whose sums over
    actions were its occupancy; ``flagged`` (N,) and ``threshold`` as served (default: the
    detector's ``scores_ > threshold_``).
    """
    counts = np.asarray(counts, dtype=np.int64)
    occ = counts.sum(axis=2).astype(np.float64)  # (N, n)
    contrib = score_contributions(det, P, occ)
    scores = np.asarray(det.scores_, dtype=np.float64)
    thr = float(det.threshold_ if threshold is None else threshold)
    flags = scores > thr if flagged is None else np.asarray(flagged, dtype=bool)
    tot = occ.sum(axis=1)
    share = occ / np.maximum(tot, 1e-300)[:, None]
    has = tot > 0
    ref = has & ~flags
    sums = {k: (share[mask].sum(axis=0), counts[mask].sum(axis=0), int(mask.sum()))
            for k, mask in (("ref", ref), ("all", has))}  # fmt: skip
    metric = str(det.metric_)
    out = []
    for i in range(scores.size):
        key = "ref" if int(ref.sum()) - int(ref[i]) > 0 else "all"
        s_sum, q_sum, k = sums[key]
        own = ref[i] if key == "ref" else has[i]
        k_i = k - int(own)
        maj_share = (s_sum - share[i] * own) / max(k_i, 1)
        maj_q = q_sum - counts[i] * int(own)
        entries = _pick_states(contrib[i], share[i], top)
        states = [
            _state_entry(disc, s, float(contrib[i, s]), share[i], maj_share, counts[i, s],
                         maj_q[s])
            for s in entries
        ]  # fmt: skip
        score = float(scores[i])
        most = int(np.argmax(share[i]))
        dwell = (
            _state_entry(disc, most, float(contrib[i, most]), share[i], maj_share, counts[i, most],
                         maj_q[most]) if has[i] else None
        )  # fmt: skip
        first = states[0] if states else None
        out.append({
            "summary": _summary(metric, score, thr, bool(flags[i]), first, contrib[i], dwell),
            "metric": metric,
            "score": round(score, 12),
            "states": states,
        })  # fmt: skip
    return out


def _pick_states(contrib: FloatArray, share: FloatArray, top: int) -> list[int]:
    """The visited states adding most to the score (up to ``top``); when none adds anything,
    the ``TOP_PLAIN`` states the agent spends most time in."""
    visited = np.flatnonzero(share > 0)
    pos = visited[contrib[visited] > 0]
    if pos.size:
        order = pos[np.lexsort((-share[pos], -contrib[pos]))]
        return [int(s) for s in order[:top]]
    order = visited[np.lexsort((-contrib[visited], -share[visited]))]
    return [int(s) for s in order[: min(top, TOP_PLAIN)]]
