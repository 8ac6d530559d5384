"""Detection thresholds on the distances d(R_0, R_i): an agent is anomalous when score > threshold.

- ``threshold_eps``: a fixed eps (the paper's rule).
- ``threshold_contamination``: flag the fraction ``contamination`` with the largest scores.
- ``threshold_auto``: no tuning; see its docstring for the rule and why.
- ``threshold_regret``: the automatic rule of the dwelling-regret score (``score="regret"``).
- ``threshold_chi2``: the automatic rule of the robust chi-square score (``score="chi2"``).

``JointIRLDetector(threshold=...)`` takes one ``Threshold``: "auto" (the automatic rule of its
score), a number (the paper's eps) or a ``Contamination`` (the share to flag);
``threshold_choice`` makes one from the user-facing eps and contamination settings.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, TypeAlias

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

AUTO_FLOOR = 0.2  # normalised distance at or below which the automatic rule flags nobody
AUTO_K = 3.0  # robust z-score of the automatic rule's fallback fence
AUTO_SEPARATION = 3.0  # cluster separation [pooled standard deviations] the rule needs
REGRET_FLOOR = 0.01  # regret [fraction of R_0's range per step] at or below which nobody is flagged
_MAD_SCALE = 1.4826  # MAD of a normal distribution times this is its standard deviation


def _scores(scores: FloatArray) -> FloatArray:
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim != 1:
        raise ValueError(f"scores: expected shape (N,), got {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError("scores: contain NaN or infinity")
    return s


def threshold_eps(scores: FloatArray, eps: float) -> float:
    """The fixed threshold ``eps`` (>= 0, may be inf); ``scores`` are only validated."""
    _scores(scores)
    if not eps >= 0:  # also rejects NaN; eps = inf flags nobody
        raise ValueError(f"eps: must be a number >= 0, got {eps}")
    return float(eps)


def threshold_contamination(scores: FloatArray, contamination: float) -> float:
    """A threshold that flags the ceil(contamination * N) largest scores (ties may flag fewer).

    ``contamination`` in [0, 0.5]. Returns the largest score when nothing is to be flagged.
    """
    s = _scores(scores)
    if not (0.0 <= contamination <= 0.5):
        raise ValueError(f"contamination: must lie in [0, 0.5], got {contamination}")
    if s.size == 0:
        return 0.0
    k = int(np.ceil(contamination * s.size - 1e-9))
    ordered = np.sort(s)[::-1]
    if k == 0:
        return float(ordered[0])
    # the threshold sits at the (k+1)-th largest score: the k largest lie above it
    return float(ordered[k]) if k < s.size else float(min(ordered[-1], 0.0) - 1e-12)


def two_cluster_split(y: FloatArray) -> tuple[float, float]:
    """Otsu's split of a 1-D sample: (threshold, separation).

    The threshold maximises the between-cluster variance of {y <= t} and {y > t}; the
    separation is the distance of the two cluster means in pooled within-cluster standard
    deviations (0 when the sample cannot be split).
    """
    x = np.sort(y)
    n = x.size
    if n < 3 or x[-1] - x[0] < 1e-12:
        return float(x[-1]) if n else 0.0, 0.0
    c, c2 = np.cumsum(x), np.cumsum(x * x)
    i = np.arange(1, n)
    m1, m2 = c[:-1] / i, (c[-1] - c[:-1]) / (n - i)
    k = int(np.argmax(i * (n - i) * (m1 - m2) ** 2))
    j = k + 1
    var = (c2[k] - j * m1[k] ** 2 + (c2[-1] - c2[k]) - (n - j) * m2[k] ** 2) / n
    return float((x[k] + x[k + 1]) / 2), float((m2[k] - m1[k]) / np.sqrt(max(var, 1e-24)))


def _majority_split(y: FloatArray, separation: float) -> float | None:
    """Upper edge of the majority's cluster of y (step 2 of ``threshold_auto``); None when
    no split is accepted."""
    x, thr = y, None
    while x.size >= 3:
        t, sep = two_cluster_split(x)
        lower = x[x <= t]
        if sep < separation or lower.size <= y.size / 2 or lower.size == x.size:
            break  # (the last: no split, e.g. equal values; with separation 0 it looped)
        thr, x = t, lower
    return thr


def mad_fence(s: FloatArray, k: float = AUTO_K) -> float:
    """median + k * 1.4826 * MAD: the robust z-score fence, the textbook label-free outlier rule
    for a score without a threshold of its own (step 3 of ``threshold_auto``, the fallback of
    ``threshold_regret``; the families benchmark's baselines use it too)."""
    from scipy.stats import median_abs_deviation

    return float(np.median(s)) + k * _MAD_SCALE * float(median_abs_deviation(s))


def threshold_auto(
    scores: FloatArray,
    *,
    separation: float = AUTO_SEPARATION,
    k: float = AUTO_K,
    floor: float = AUTO_FLOOR,
) -> float:
    """The automatic threshold: the upper edge of the majority's cluster of scores.

    1. Work on y = log(score + floor): distances span orders of magnitude (an agent whose
       policy needs a reward of a different shape scores 10 to 100 times one that is merely
       noisy), and the log makes clusters comparable; ``floor`` keeps exact zeros finite.
    2. Split y in two clusters (Otsu, ``two_cluster_split``). Keep the split when the means
       are at least ``separation`` (3) pooled standard deviations apart and the lower cluster
       still holds the majority of all agents (the paper's |M^c| > |M|); then split the lower
       cluster again, and so on: agents outside the majority's cluster are anomalous however
       many clusters they form. A unimodal sample is not split: a Gaussian's two halves lie
       about 2.7 pooled standard deviations apart, and a uniform's (3.5) splits near the
       median, which leaves no majority below.
    3. Without an accepted split, fall back to median + k * 1.4826 * MAD (a robust 3-sigma
       fence; 1.4826 * MAD estimates a normal standard deviation).
    4. Never below ``floor`` (normalised units of ``JointIRLDetector.scores_``: 0.2 is a
       fifth of R_0's range): a reward closer to R_0 than that is never flagged, and with
       all scores equal or near zero nobody is. Partial observation leaves normal agents
       with scores up to about 0.2 (measured), hence this value.

    Chosen against the MAD fence alone, a single Otsu split (linear or log) and fixed eps
    on the paper's case A and on synthetic 27-state data (docs/solver.md, "Thresholds").
    """
    s = _scores(scores)
    if s.size == 0:
        return float(floor)
    t = _majority_split(np.log(s + floor), separation)
    thr = mad_fence(s, k) if t is None else float(np.exp(t) - floor)
    return float(max(floor, thr))


def threshold_regret(
    regret: FloatArray, *, k: float = AUTO_K, floor: float = REGRET_FLOOR
) -> float:
    """The automatic threshold of the regret (``score="regret"``).

    1. Work on the regrets clipped at 0 (a negative regret means as little as 0: the agent
       forgoes nothing) and on their values, not their log (normal agents' regrets sit near 0
       rather than spanning orders of magnitude like the distances).
    2. Split them in two clusters (Otsu, ``two_cluster_split``). While the agents above the cut
       are not a minority (the paper's |M^c| > |M|), the majority's cluster reaches past the
       cut: split the regrets above it again, and so on, until the cluster below holds the
       majority. Only where no split gets there (too few or equal values above the cut):
       median + k * 1.4826 * MAD of the signed regrets.
    3. Never below ``floor`` (1 % of R_0's range per step).

    No separation test, unlike ``threshold_auto``: at anomaly rates of 10 to 40 % the two
    groups of regrets overlap (screen and measurements in docs/case-b.md), and a test of 2.5
    pooled standard deviations halved the aggressive profile's F1 (0.61 to 0.37). The price:
    where the regret carries no signal but spreads widely, the upper cluster is flagged
    anyway (18 of 80 agents of the low-density example in docs/detect.md, ROC AUC 0.38);
    ``eps`` or ``contamination`` are the way out there.

    Why split again rather than take the fence at once: where Otsu's first cut lies below the
    median (a clump of zero regrets splits off first), the fence flagged nobody in 22 of 254
    recorded families cells (F1 0 in each, one ranked at AUC 0.96); splitting the upper part
    again raises the mean F1 on 6 of the 24 families of the choice cells and lowers it on none
    (docs/results.md, "Threshold rules for the regret").
    """
    s = _scores(regret)
    if s.size < 3:
        return float(max(floor, mad_fence(s, k))) if s.size else float(floor)
    return float(max(floor, majority_cut(np.maximum(s, 0.0), s, k)))


def majority_cut(c: FloatArray, s: FloatArray, k: float = AUTO_K) -> float:
    """Otsu's split of c (``two_cluster_split``), split again above the cut while the values
    above it are not a minority (the paper's |M^c| < |M|); where no split leaves the majority
    below, ``mad_fence`` of s (step 2 of ``threshold_regret``)."""
    t, _ = two_cluster_split(c)
    upper = c[c > t]
    # each split of the values above t lies within them, so ``upper`` shrinks every round
    while np.count_nonzero(c <= t) <= c.size / 2 and upper.size >= 3:
        t, _ = two_cluster_split(upper)
        upper = upper[upper > t]
    if np.count_nonzero(c <= t) <= c.size / 2:
        t = mad_fence(s, k)
    return float(t)


CHI2_QUANTILE = 0.95  # the chi-square law's quantile that the threshold never goes below


def threshold_chi2(d2: FloatArray, dof: int, quantile: float = CHI2_QUANTILE) -> float:
    """The automatic threshold of the robust chi-square score (``solver.occupancy``): the larger
    of two cuts.

    1. The majority's cut of d2^(1/3): the cube root of a chi-square variable is close to
       normal (Wilson and Hilferty), so there the majority is one symmetric cluster and the
       anomalous drivers lie above it; ``majority_cut`` (Otsu's split, again above while the
       drivers above are not a minority) falls between them, with no assumption on how many
       are anomalous beyond their being fewer than half.
    2. The chi-square law's ``quantile`` with ``dof`` degrees of freedom, scaled to the drivers'
       median d2 (anomalous drivers above the majority raise that median, so the floor errs
       high, never low): a split always finds two groups, also in traffic where nobody is
       anomalous, and the law keeps it from flagging the upper half of one group.

    Measured on seed 0 of the families benchmark (docs/results.md, "The chi-square score's
    features and threshold"): F1 0.56, against 0.50-0.54 for the law alone (at the 95, 97.5
    and 99 % quantiles), whose tail flags normal drivers wherever the features are known
    precisely, 0.55 for the cut of log d2, and 0.56 for a two-component mixture or the law
    scaled at the 25th percentile. The cut alone is 0.03 higher there, on cells that all hold
    anomalous drivers; in traffic with none it flags close to half.
    """
    d2 = _scores(d2)
    if dof <= 0 or d2.size == 0:
        return 0.0  # no feature varies: nobody stands out
    law = chi2_law(d2, dof, quantile)
    if d2.size < 3:
        return law
    r = np.cbrt(d2)
    return max(law, float(majority_cut(r, r)) ** 3)


def chi2_law(d2: FloatArray, dof: int, quantile: float) -> float:
    """The chi-square law's ``quantile`` with ``dof`` degrees of freedom, scaled to the median
    of d2 (step 2 of ``threshold_chi2``)."""
    from scipy.stats import chi2

    scale = float(np.median(d2)) / float(chi2.ppf(0.5, dof))
    return float(chi2.ppf(quantile, dof)) * max(scale, 0.0)


@dataclass(frozen=True)
class Contamination:
    """A threshold choice: flag the ``share`` (in [0, 0.5]) of agents with the largest scores
    (``threshold_contamination``)."""

    share: float

    def __post_init__(self) -> None:
        if isinstance(self.share, bool) or not 0.0 <= self.share <= 0.5:
            raise ValueError(f"contamination: must lie in [0, 0.5], got {self.share!r}")


Threshold: TypeAlias = Literal["auto"] | float | Contamination


def check_threshold(threshold: object) -> None:
    """Raise ValueError naming ``threshold`` unless it is a ``Threshold``: "auto", a number
    >= 0 (may be inf) or a ``Contamination``."""
    if threshold == "auto" or isinstance(threshold, Contamination):
        return
    if (
        isinstance(threshold, bool)
        or not isinstance(threshold, int | float)
        or not threshold >= 0  # also rejects NaN; eps = inf flags nobody
    ):
        raise ValueError(
            f'threshold: must be "auto", a number >= 0 (eps) or a Contamination, got {threshold!r}'
        )


def threshold_choice(eps: float | None, contamination: float | None) -> Threshold:
    """The ``Threshold`` of the user-facing settings: a fixed eps, a contamination share, or
    (both None) the automatic rule. Setting both is an error."""
    if eps is not None and contamination is not None:
        raise ValueError("set at most one of eps and contamination")
    if eps is not None:
        return float(eps)
    if contamination is not None:
        return Contamination(contamination)
    return "auto"
