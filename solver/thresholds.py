"""Detection thresholds on the distances d(R_0, R_i): an agent is anomalous when score > threshold.

- ``threshold_eps``: a fixed eps (the paper's rule).
- ``threshold_contamination``: flag the fraction ``contamination`` with the largest scores.
- ``threshold_auto``: no tuning; see its docstring for the rule and why.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

AUTO_FLOOR = 0.05  # normalised distance below which nobody is flagged by the automatic rule
AUTO_K = 3.0  # robust z-score of the automatic rule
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


def threshold_auto(scores: FloatArray, *, k: float = AUTO_K, floor: float = AUTO_FLOOR) -> float:
    """max(floor, median + k * 1.4826 * MAD) of the scores.

    Rationale: normal agents are the majority (the paper's assumption |M^c| > |M|), so the
    median and the median absolute deviation (MAD) describe them whatever the anomalies do;
    1.4826 * MAD estimates their standard deviation, and k = 3 robust standard deviations is
    the usual outlier fence. Normal agents often share R_0 exactly (score 0), which makes the
    MAD 0; the floor (in the normalised units of ``JointIRLDetector.scores_``) then keeps
    agents whose reward differs from R_0 by less than 5 % of R_0's range from being flagged,
    and makes the rule flag nobody when all scores are equal or near zero.
    """
    s = _scores(scores)
    if s.size == 0:
        return float(floor)
    med = float(np.median(s))
    mad = float(np.median(np.abs(s - med)))
    return float(max(floor, med + k * _MAD_SCALE * mad))
