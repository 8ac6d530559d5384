"""Why an agent scores what it scores under the robust chi-square score (``score="chi2"``).

The score is d2_i = sum_k c_ik with c_ik = (x_i - mu)_k (S^-1 (x_i - mu))_k over the agent's
shares x_i (``solver.occupancy``): its time headway while following, its acceleration and its
lane changes, against the majority's robust centre mu. The explanation lists the shares that
add most, each with the agent's value and the majority's, and their contributions, which sum
exactly to the score (a contribution is negative where the shares' correlation takes some
back). Words come from the ``Discretization`` cuts (``detection.words``).

Explanation shape (JSON-able): ``{"summary": str, "metric": "chi2", "score": float,
"shares": [{"share": label, "text": str, "value": float, "majority_value": float,
"contribution": float}], "states": [...]}``, where every share carries its contribution
(``shares`` lists all of them, largest first) and ``states`` the states the agent spends
most time in, as ``detection.explain`` words them, with contribution 0 (the score is not a
sum over states).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.explain import _agent_states, _Majority
from detection.words import action_words, bin_ranges, gap_cuts_of, vocabulary
from solver.discretize import Discretization

FloatArray = NDArray[np.float64]
TOP_SHARES = 3  # shares named in the summary at most
TOP_STATES = 2  # states listed (by time share)


def _pct(x: float) -> str:
    return "under 1 %" if 0 < x < 0.005 else f"{100.0 * x:.0f} %"


def share_words(disc: Discretization, labels: tuple[str, ...]) -> list[tuple[str, str]]:
    """(what the share measures, of what) for each share label of ``solver.occupancy``."""
    heads = bin_ranges(gap_cuts_of(disc), "s")
    n_acc = disc.n_accel_bins
    mid = 1 if n_acc == 3 else n_acc // 2
    out: list[tuple[str, str]] = []
    k_gap = k_acc = 0
    for lab in labels:
        if lab.startswith("following at"):
            out.append((f"follows at a time headway of {heads[k_gap][0]}", "of its following time"))
            k_gap += 1
        elif lab.startswith("accel"):
            a = k_acc if k_acc < mid else k_acc + 1
            out.append((action_words(disc, a).split(" and ")[0], "of its time"))
            k_acc += 1
        else:
            out.append(("changes lane", "of its samples"))
    return out


def explain_chi2(
    det: Any,
    counts: NDArray[np.int64],
    disc: Discretization,
    flags: NDArray[np.bool_],
    thr: float,
    avg: FloatArray | None,
) -> list[dict[str, Any]]:
    """One explanation per agent of a detector fitted with ``score="chi2"``."""
    feats, fit = det.features_, det.chi2_
    contrib = fit.contributions(feats.X)  # a chi2 fit always sets features_ and chi2_
    centre = np.median(feats.X, axis=0)
    centre[fit.used] = fit.location
    words = share_words(disc, feats.labels)
    voc = vocabulary(disc)
    counts = np.asarray(counts, dtype=np.int64)
    occ = counts.sum(axis=2).astype(np.float64)
    tot = occ.sum(axis=1)
    share = occ / np.maximum(tot, 1.0)[:, None]
    majority = _Majority(share, counts, (tot > 0) & ~flags, tot > 0)
    acts = counts.argmax(axis=2)
    no_contribution = np.zeros(occ.shape[1])
    scores = np.asarray(det.scores_, dtype=np.float64)
    out = []
    for i in range(scores.size):
        shares = [
            {
                "share": feats.labels[k],
                "text": f"{words[k][0]} in {_pct(float(feats.X[i, k]))} {words[k][1]} "
                f"(most drivers: {_pct(float(centre[k]))})",
                "value": round(float(feats.X[i, k]), 6),
                "majority_value": round(float(centre[k]), 6),
                "contribution": round(float(contrib[i, k]), 12),
            }
            for k in np.argsort(-contrib[i], kind="stable")
        ]
        # where it drives, worded as the regret's explanation words states (no contribution:
        # the score is a sum over shares, not states)
        states, _ = _agent_states(voc, no_contribution, share[i], acts[i], *majority.of(i),
                                  top=TOP_STATES, scored=bool(tot[i] > 0))  # fmt: skip
        score = float(scores[i])
        compared = score if avg is None else float(avg[i])
        what = f"chi-square {compared:.3g}" + (
            "" if avg is None else f" (averaged; {score:.3g} now)"
        )
        out.append({
            "summary": _summary(what, compared, thr, bool(flags[i]), shares, score, tot[i] > 0),
            "metric": "chi2", "score": round(score, 12), "shares": shares, "states": states,
        })  # fmt: skip
    return out


def _summary(
    what: str, score: float, thr: float, flagged: bool, shares: list[dict[str, Any]],
    d2: float, scored: bool,
) -> str:  # fmt: skip
    if not scored:
        return f"Not scored: no state visited often enough ({what})."
    if not flagged and score <= thr:
        return f"Drives like the majority: {what}, under the threshold {thr:.3g}."
    pos = [e for e in shares if e["contribution"] > 0][:TOP_SHARES]
    if flagged and score <= thr:
        head = f"Still flagged: {what}, under the threshold {thr:.3g} but not far enough"
    else:
        head = f"{'Flagged' if flagged else 'Not flagged yet'}: {what} over the threshold {thr:.3g}"
    if not pos or d2 <= 0:
        return head + "."
    parts = [f"{_pct(e['contribution'] / d2)} of it because it {e['text']}" for e in pos]
    back = (
        " (the correlated shares take some back)"
        if sum(e["contribution"] for e in pos) > d2
        else ""
    )
    return f"{head}; " + "; ".join(parts) + back + "."
