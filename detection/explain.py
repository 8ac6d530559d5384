"""Why an agent scores what it scores: its features, its actions against R_0's, in words.

The default score, the robust chi-square (``score="chi2"``, ``solver.occupancy``), is explained
feature by feature: d2_i = sum_k c_ik, with the agent's value of each feature and the majority's
(``shares``; the contributions sum exactly to the score, one is negative where the features'
correlation takes some back). The same explanation then says where the agent's actions depart
from the majority's reward (``actions``): in every state it visits, its actions against the soft
policy pi_0 of R_0 (``solver.soft_policy``, the reward whose policy best predicts the drivers
not flagged), as the cells of its action deviance

    G_i = sum_{s, a} 2 Q_i(s, a) log(Q_i(s, a) / (n_i(s) pi_0(a|s))),

whose parts (one per state, each >= 0) sum exactly to G_i; the states with the largest parts are
worded ("with a time headway of 3-4.5 s, closing on its leader by over 4 m/s, the majority
(R_0's soft policy) brake (under -0.5 m/s²) and keep their lane 22 % of the time, this driver
71 %"). ``departure`` names the states whose value
R_i(s) - R_0(s) (``agent_rewards_``, in nats) lies furthest from 0: what the agent's reward
prefers where the majority's does not.

The regret (``score="regret"``) and the paper's distances (``--score distance``) are explained
state by state (exact). The regret under R_0 (``solver.mdp.regret_contributions``, divided by
R_0's range ``score_scale_``):

    regret_i = sum_s c_i(s),
    c_i(s) = sum_a q_i(s, a) [((1 - gamma) V*(s) - R_0(s)) + (1 - gamma) (V*(s) - Q*(s, a))] / range

with q_i(s, a) the agent's share of samples in s with action a, V* the optimal value of the
program's R_0 minus the action costs and Q* its action values: what dwelling in s forgoes, plus
what the agent's actions there forgo. The score is max(regret_i, 0). So the contributions c_i(s)
sum to the agent's signed regret (``regret_``), and to its score whenever that is positive; a
contribution is negative where P says a state cannot be held that the agent holds. For the
paper's distances the contribution is |R_i(s) - R_0(s)| / range on the visited states, divided
by their number for "l1" (the contributions then sum to the score) and not for "linf" (their
maximum is the score).

States and actions are worded from the ``Discretization`` cuts (``detection.words``).
"The majority" of an agent is every unflagged agent but itself (every other agent when none is
unflagged): its share of a state is their mean share, its action there their most frequent one.

Explanation shape (JSON-able; the live page and ``tas detect --json`` read it):
``{"summary": str, "metric": str, "score": float, "states": [{"state": label, "text": str,
"share": float, "majority_share": float, "contribution": float, "action": label,
"majority_action": label or "none", "state_index": int, "action_text": str,
"majority_action_text": str}]}``; shares are fractions of samples in [0, 1]. For the chi-square
score ``states`` are the states of the largest action-deviance parts (``contribution``: the
part; ``rate`` and ``majority_rate``: how often the agent and pi_0 take ``action`` there), and
the explanation adds ``shares`` ([{"share": label, "text", "value", "majority_value",
"contribution"}], every feature), ``actions`` ({"deviance": G_i}) and ``departure``
([{"state", "text", "value"}]).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.words import Vocabulary, vocabulary
from solver.discretize import Discretization
from solver.mdp import regret_contributions
from solver.occupancy import from_score_space
from solver.soft_policy import action_deviance

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

TOP_STATES = 3  # states listed for an agent with a positive score
TOP_SHARES = 3  # features named in the chi-square summary at most
TOP_DEPARTURES = 3  # states of the largest |R_i - R_0| listed
TOP_PLAIN = 2  # states listed (by time share) for an agent whose states add nothing
NO_ACTION = "none"  # majority_action where no other driver was seen


def score_contributions(det: Any, P: FloatArray, counts: IntArray) -> FloatArray:
    """Per agent and state, the contribution to the score of a fitted ``JointIRLDetector``
    (module docstring); P (m, n, n), counts (N, n, m) samples per agent, state and action
    -> (N, n)."""
    active = (np.asarray(det.block_of_) >= 0)[:, None]
    r0 = np.asarray(det.r0_, dtype=np.float64)
    scale = float(det.score_scale_)
    if det.score == "regret":
        c = regret_contributions(P, r0, float(det.gamma), counts, np.asarray(det.action_costs_))
        out: FloatArray = np.where(active, c / scale, 0.0)
        return out
    diff = np.abs(np.asarray(det.rewards_, dtype=np.float64) - r0[None, :]) / scale  # 0 unvisited
    if det.distance_ == "l1" and det.formulation.normalize:
        visited = np.asarray(counts).sum(axis=2) > 0
        diff = diff / np.maximum(visited.sum(axis=1, keepdims=True), 1)
    res: FloatArray = np.where(active, diff, 0.0)
    return res


def _pct(x: float) -> str:
    return "under 1 %" if 0 < x < 0.005 else f"{100.0 * x:.0f} %"


def _metric_words(metric: str) -> str:
    return "regret" if metric == "regret" else "distance to R_0"


def _state_entry(
    voc: Vocabulary,
    s: int,
    contribution: float,
    share: float,  # the agent's share of samples in s
    maj_share: float,  # the majority's mean share in s
    a: int,  # the agent's most frequent action in s
    maj_a: int,  # the majority's most frequent action in s, -1: none seen there
    maj_gap: int,  # the gap bin the majority keeps most at the speed of s, -1: none seen
) -> dict[str, Any]:
    text = f"keeps {voc.states[s]}"
    if maj_gap >= 0 and maj_gap != voc.parts[s][2]:
        text += f", where most drivers at that speed keep {voc.gaps[maj_gap]}"
    text += f"; {_pct(share)} of its time (most drivers: {_pct(maj_share)})"
    mine = voc.acts[a]
    if maj_a < 0:
        text += f"; there it {mine}, where no other driver is seen"
    elif maj_a == a:
        text += f"; there it {mine}, as most drivers do"
    else:
        text += f"; there it {mine} where most drivers {voc.acts_plural[maj_a]}"
    return {
        "state": voc.labels[s],
        "text": text,
        "share": round(share, 6),
        "majority_share": round(maj_share, 6),
        "contribution": round(contribution, 12),
        "action": voc.actions[a],
        "majority_action": voc.actions[maj_a] if maj_a >= 0 else NO_ACTION,
        "state_index": s,
        "action_text": mine,
        "majority_action_text": "" if maj_a < 0 else voc.acts_plural[maj_a],
    }


def _summary(
    what: str,
    score: float,
    thr: float,
    flagged: bool,
    top: dict[str, Any] | None,
    contrib: FloatArray,
    dwell: dict[str, Any] | None,
) -> str:
    """One sentence: flagged or not, the score (``what``: named, with its value) against the
    threshold, and the state that adds most (flagged, or over the threshold) or where the agent
    spends most time (otherwise)."""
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
    if flagged and score <= thr:  # the service's flag clears only well under the threshold
        head = f"Still flagged: {what}, under the threshold {thr:.3g} but not far enough"
    else:
        head = f"{'Flagged' if flagged else 'Not flagged yet'}: {what} over the threshold {thr:.3g}"
    return f"{head}; {part} from keeping {doing(top)} ({_pct(top['share'])} of its time)."


def explain_agents(
    det: Any,
    P: FloatArray,
    counts: IntArray,
    disc: Discretization,
    *,
    flagged: NDArray[np.bool_] | None = None,
    threshold: float | None = None,
    flag_scores: FloatArray | None = None,
    top: int = TOP_STATES,
) -> list[dict[str, Any]]:
    """One explanation per agent of a fitted ``JointIRLDetector`` (module docstring).

    P (m, n, n) the model it was fitted on; counts (N, n, m) the action counts whose sums over
    actions were its occupancy; ``flagged`` (N,) and ``threshold`` as served (default: the
    detector's ``scores_ > threshold_``); ``flag_scores`` (N,) what the flag compares with the
    threshold when that is not this fit's score (the service's average over solves). The
    contributions always decompose this fit's score, the explanation's ``score``.
    """
    counts = np.asarray(counts, dtype=np.int64)
    scores = np.asarray(det.scores_, dtype=np.float64)
    thr = float(det.threshold_ if threshold is None else threshold)
    flags = scores > thr if flagged is None else np.asarray(flagged, dtype=bool)
    avg = None if flag_scores is None else np.asarray(flag_scores, dtype=np.float64)
    if det.score == "chi2":
        return _explain_chi2(det, counts, disc, flags, thr, avg)
    occ = counts.sum(axis=2).astype(np.float64)  # (N, n)
    contrib = score_contributions(det, P, counts)
    tot = occ.sum(axis=1)
    share = occ / np.maximum(tot, 1e-300)[:, None]
    has = tot > 0
    majority = _Majority(share, counts, has & ~flags, has)
    metric = str(det.metric_)
    voc = vocabulary(disc)
    acts = counts.argmax(axis=2)  # (N, n) each agent's most frequent action per state
    out = []
    for i in range(scores.size):
        states, dwell = _agent_states(
            voc, contrib[i], share[i], acts[i], *majority.of(i), top=top, scored=bool(has[i])
        )
        score = float(scores[i])
        first = states[0] if states else None
        what, compared = f"{_metric_words(metric)} {score:.3g}", score
        if avg is not None:
            compared = float(avg[i])
            what = f"{_metric_words(metric)} {compared:.3g} (averaged over solves; {score:.3g} now)"
        out.append(
            {
                "summary": _summary(what, compared, thr, bool(flags[i]), first, contrib[i], dwell),
                "metric": metric,
                "score": round(score, 12),
                "states": states,
            }
        )
    return out


def _agent_states(
    voc: Vocabulary,
    contrib: FloatArray,  # (n,) the agent's contributions
    share: FloatArray,  # (n,) its shares
    acts: IntArray,  # (n,) its most frequent action per state
    maj_share: FloatArray,  # (n,) its majority's mean shares
    maj_q: IntArray,  # (n, m) its majority's pooled action counts
    *,
    top: int,
    scored: bool,
) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """The entries of the states behind the score, and of the state it spends most time in."""
    maj_a = np.where(maj_q.sum(axis=1) > 0, maj_q.argmax(axis=1), -1)  # (n,)
    at_speed = maj_share.reshape(voc.grid).sum(axis=1)  # (n_v, n_gap)
    gap_of_v = np.where(at_speed.sum(axis=1) > 0, at_speed.argmax(axis=1), -1)  # (n_v,)

    def entry(s: int) -> dict[str, Any]:
        return _state_entry(
            voc,
            s,
            float(contrib[s]),
            float(share[s]),
            float(maj_share[s]),
            int(acts[s]),
            int(maj_a[s]),
            int(gap_of_v[voc.parts[s][0]]),
        )

    states = [entry(s) for s in _pick_states(contrib, share, top)]
    return states, entry(int(np.argmax(share))) if scored else None


class _Majority:
    """Every agent's majority: the unflagged agents but itself (every other agent with samples
    when no other is unflagged); their mean shares (n,) and pooled action counts (n, m)."""

    def __init__(
        self, share: FloatArray, counts: IntArray, ref: NDArray[np.bool_], has: NDArray[np.bool_]
    ) -> None:
        self.share, self.counts, self.ref, self.has = share, counts, ref, has
        self.sums = {
            key: (share[mask].sum(axis=0), counts[mask].sum(axis=0), int(mask.sum()))
            for key, mask in (("ref", ref), ("all", has))
        }

    def of(self, i: int) -> tuple[FloatArray, IntArray]:
        key = "ref" if self.sums["ref"][2] - int(self.ref[i]) > 0 else "all"
        s_sum, q_sum, k = self.sums[key]
        own = int(self.ref[i] if key == "ref" else self.has[i])
        maj_share: FloatArray = (s_sum - self.share[i] * own) / max(k - own, 1)
        maj_q: IntArray = q_sum - self.counts[i] * own
        return maj_share, maj_q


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


def feature_text(disc: Discretization, label: str, value: float, majority: float) -> str:
    """What feature ``label`` of ``solver.occupancy`` says of a driver, with the majority's."""
    if label == "headway q10":
        cuts = disc.gap_cuts
        unit = "s" if disc.gap_mode == "headway" else "m"
        what = "a time headway" if unit == "s" else "a gap"
        if value >= cuts[-1]:
            return (
                f"hardly ever follows anyone closer than {_g(cuts[-1])} {unit} "
                f"(most drivers: {what} of {_g(majority)} {unit} or less in a tenth of "
                "their following time)"
            )
        return (
            f"keeps {what} of {_g(value)} {unit} or less in a tenth of its following time "
            f"(most drivers: {_g(majority)} {unit})"
        )
    if label == "action spread":
        return (
            f"mixes its actions within a state more than most drivers (an entropy of "
            f"{value:.2f} nats against {majority:.2f})"
        )
    cuts = disc.accel_cuts_mps2
    mid = disc.n_accel_bins // 2
    lo, hi = cuts[mid - 1], cuts[mid]
    return (
        f"accelerates or brakes (outside {_g(lo)} to {_g(hi)} m/s^2) in {_pct(value)} of "
        f"its time (most drivers: {_pct(majority)})"
    )


def _g(x: float) -> str:
    return f"{x:.2g}" if abs(x) < 10 else f"{x:.0f}"


def _explain_chi2(
    det: Any,
    counts: IntArray,
    disc: Discretization,
    flags: NDArray[np.bool_],
    thr: float,
    avg: FloatArray | None,
) -> list[dict[str, Any]]:
    """One explanation per agent of a detector fitted with ``score="chi2"`` (module docstring)."""
    feats, fit = det.features_, det.chi2_
    Z = feats.Z  # a chi2 fit always sets features_ and chi2_
    contrib = fit.contributions(Z)
    centre_z = np.median(Z, axis=0)  # a feature without spread: its common value
    two = fit.used.copy()
    if fit.one_sided is not None:
        two[fit.one_sided] = False
        if fit.used[fit.one_sided]:
            centre_z[fit.one_sided] = fit.centre
    centre_z[two] = fit.location
    centre = from_score_space(centre_z[None, :])[0]  # in the features' units
    voc = vocabulary(disc)
    occ = counts.sum(axis=2).astype(np.float64)
    tot = occ.sum(axis=1)
    share = occ / np.maximum(tot, 1.0)[:, None]
    majority = _Majority(share, counts, (tot > 0) & ~flags, tot > 0)
    soft, ind = det.majority_reward_, det.agent_rewards_
    scores = np.asarray(det.scores_, dtype=np.float64)
    out = []
    for i in range(scores.size):
        shares = [
            {
                "share": feats.labels[k],
                "text": feature_text(disc, feats.labels[k], float(feats.X[i, k]), float(centre[k])),
                "value": round(float(feats.X[i, k]), 6),
                "majority_value": round(float(centre[k]), 6),
                "contribution": round(float(contrib[i, k]), 12),
            }
            for k in np.argsort(-contrib[i], kind="stable")
        ]
        entry: dict[str, Any] = {"metric": "chi2", "score": round(float(scores[i]), 12)}
        cells: list[dict[str, Any]] = []
        if soft is not None and tot[i] > 0:
            cells, G = _action_cells(voc, counts[i], soft.policy, share[i], majority.of(i)[0])
            entry["actions"] = {"deviance": round(G, 9)}
        if ind is not None and tot[i] > 0:
            entry["departure"] = _departures(voc, ind.departure[i], occ[i] > 0)
        compared = float(scores[i]) if avg is None else float(avg[i])
        what = f"chi-square {compared:.3g}" + (
            "" if avg is None else f" (averaged; {float(scores[i]):.3g} now)"
        )
        first = cells[0] if cells else None
        summary = _summary_chi2(what, compared, thr, bool(flags[i]), shares, first, tot[i] > 0)
        out.append({"summary": summary, **entry, "shares": shares, "states": cells})
    return out


def _action_cells(
    voc: Vocabulary,
    q: IntArray,  # (n, m) the agent's counts
    pi0: FloatArray,  # (n, m) R_0's soft policy
    share: FloatArray,  # (n,) the agent's share of time per state
    maj_share: FloatArray,  # (n,) its majority's mean share per state
) -> tuple[list[dict[str, Any]], float]:
    """The states of the largest parts of the agent's action deviance against pi0, worded,
    and the deviance G_i (the sum of all parts)."""
    dev = action_deviance(q, pi0)
    part = dev.deviance.sum(axis=1)  # (n,) each state's G-test statistic, >= 0
    visited = np.flatnonzero(share > 0)
    order = visited[np.lexsort((-share[visited], -part[visited]))][:TOP_STATES]
    cells = []
    for s in order.tolist():
        own, ref = dev.driver_policy[s], dev.reference[s]
        a = int(np.argmax(np.abs(own - ref)))  # the action whose rate differs most
        maj_a = int(np.argmax(ref))
        text = (
            f"with {voc.states[s]}, the majority (R_0's soft policy) {voc.acts_plural[a]} "
            f"{_pct(float(ref[a]))} of the time, this driver {_pct(float(own[a]))} "
            f"({_pct(float(share[s]))} of its time is spent there)"
        )
        cells.append(
            {
                "state": voc.labels[s],
                "text": text,
                "share": round(float(share[s]), 6),
                "majority_share": round(float(maj_share[s]), 6),
                "contribution": round(float(part[s]), 9),
                "action": voc.actions[a],
                "majority_action": voc.actions[maj_a],
                "state_index": s,
                "action_text": voc.acts[a],
                "majority_action_text": voc.acts_plural[maj_a],
                "rate": round(float(own[a]), 6),
                "majority_rate": round(float(ref[a]), 6),
            }
        )
    return cells, dev.total


def _departures(
    voc: Vocabulary, delta: FloatArray, visited: NDArray[np.bool_]
) -> list[dict[str, Any]]:
    """The visited states whose R_i(s) - R_0(s) lies furthest from the agent's mean departure
    (R is free up to a constant), worded."""
    if not visited.any():
        return []
    d = delta - float(delta[visited].mean())
    idx = np.flatnonzero(visited)
    out = []
    for s in idx[np.argsort(-np.abs(d[idx]), kind="stable")][:TOP_DEPARTURES].tolist():
        side = "above" if d[s] > 0 else "below"
        out.append(
            {
                "state": voc.labels[s],
                "text": f"values {voc.states[s]} {abs(d[s]):.2f} nats {side} the majority",
                "value": round(float(d[s]), 6),
            }
        )
    return out


def _summary_chi2(
    what: str,
    score: float,
    thr: float,
    flagged: bool,
    shares: list[dict[str, Any]],
    cell: dict[str, Any] | None,
    scored: bool,
) -> str:
    if not scored:
        return f"Not scored: no state visited often enough ({what})."
    if not flagged and score <= thr:
        return f"Drives like the majority: {what}, under the threshold {thr:.3g}."
    pos = [e for e in shares if e["contribution"] > 0][:TOP_SHARES]
    if flagged and score <= thr:
        head = f"Still flagged: {what}, under the threshold {thr:.3g} but not far enough"
    else:
        head = f"{'Flagged' if flagged else 'Not flagged yet'}: {what} over the threshold {thr:.3g}"
    d2 = sum(e["contribution"] for e in shares)
    if not pos or d2 <= 0:
        return head + "."
    parts = [f"{_pct(e['contribution'] / d2)} of it because it {e['text']}" for e in pos]
    over = sum(e["contribution"] for e in pos) > d2
    back = " (the correlated features take some back)" if over else ""
    where = "" if cell is None else f" Where it acts least like the majority: {cell['text']}."
    return f"{head}; " + "; ".join(parts) + back + "." + where
