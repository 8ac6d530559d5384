"""Why an agent scores what it scores under the robust chi-square score (``score="chi2"``).

The score is d2_i = sum_k c_ik with c_ik = (x_i - mu)_k (S^-1 (x_i - mu))_k over the agent's
features x_i (``solver.occupancy``, the headway on a log scale): the short end of its time
headway while following and how often it accelerates or brakes, against the majority's robust
centre mu (worded in seconds and shares). The explanation lists
the features, largest contribution first, each with the agent's value and the majority's; the
contributions sum exactly to the score (one is negative where the features' correlation takes
some back). Words come from the ``Discretization`` cuts (``detection.words``).

Explanation shape (JSON-able): ``{"summary": str, "metric": "chi2", "score": float,
"shares": [{"share": label, "text": str, "value": float, "majority_value": float,
"contribution": float}], "states": [...]}``, where ``shares`` holds every feature with its
contribution and ``states`` the states the agent spends most time in, as ``detection.explain``
words them, with contribution 0 (the score is not a sum over states).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.explain import _agent_states, _Majority
from detection.words import vocabulary
from solver.discretize import Discretization
from solver.occupancy import from_score_space

FloatArray = NDArray[np.float64]
TOP_SHARES = 3  # shares named in the summary at most
TOP_STATES = 2  # states listed (by time share)


def _pct(x: float) -> str:
    return "under 1 %" if 0 < x < 0.005 else f"{100.0 * x:.0f} %"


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
    cuts = disc.accel_cuts_mps2
    mid = disc.n_accel_bins // 2
    lo, hi = cuts[mid - 1], cuts[mid]
    return (
        f"accelerates or brakes (outside {_g(lo)} to {_g(hi)} m/s^2) in {_pct(value)} of "
        f"its time (most drivers: {_pct(majority)})"
    )


def _g(x: float) -> str:
    return f"{x:.2g}" if abs(x) < 10 else f"{x:.0f}"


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
    Z = feats.Z  # a chi2 fit always sets features_ and chi2_
    contrib = fit.contributions(Z)
    centre_z = np.median(Z, axis=0)  # a feature without spread: its common value
    centre_z[fit.used] = fit.location
    centre = from_score_space(centre_z[None, :])[0]  # in the features' units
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
                "text": feature_text(disc, feats.labels[k], float(feats.X[i, k]), float(centre[k])),
                "value": round(float(feats.X[i, k]), 6),
                "majority_value": round(float(centre[k]), 6),
                "contribution": round(float(contrib[i, k]), 12),
            }
            for k in np.argsort(-contrib[i], kind="stable")
        ]
        # where it drives, worded as the regret's explanation words states (no contribution:
        # the score is a sum over shares, not states)
        states, _ = _agent_states(
            voc,
            no_contribution,
            share[i],
            acts[i],
            *majority.of(i),
            top=TOP_STATES,
            scored=bool(tot[i] > 0),
        )
        score = float(scores[i])
        compared = score if avg is None else float(avg[i])
        what = f"chi-square {compared:.3g}" + (
            "" if avg is None else f" (averaged; {score:.3g} now)"
        )
        out.append(
            {
                "summary": _summary(what, compared, thr, bool(flags[i]), shares, score, tot[i] > 0),
                "metric": "chi2",
                "score": round(score, 12),
                "shares": shares,
                "states": states,
            }
        )
    return out


def _summary(
    what: str,
    score: float,
    thr: float,
    flagged: bool,
    shares: list[dict[str, Any]],
    d2: float,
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
    if not pos or d2 <= 0:
        return head + "."
    parts = [f"{_pct(e['contribution'] / d2)} of it because it {e['text']}" for e in pos]
    back = (
        " (the correlated features take some back)"
        if sum(e["contribution"] for e in pos) > d2
        else ""
    )
    return f"{head}; " + "; ".join(parts) + back + "."
