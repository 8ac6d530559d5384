"""The robust chi-square score: how far a driver's driving lies from the majority's, either way.

A driver's counts Q_i (n, m) (samples per state and action) are summarised by two features that
carry what sets drivers apart in car following (``occupancy_features``):

- ``headway q10``: the 10th percentile of its time headway while following [s] (the gap [m] on
  states cut by distance), read from the headway bins with linear interpolation inside a bin. A
  sample follows when its headway lies below the top cut; a driver who never follows reads as
  the top cut (free driving). The short end of a driver's headways is where tailgating and
  cautious following differ most, and a quantile needs no more samples than a share does.
- ``accelerating or braking``: the share of its samples outside the middle acceleration bin.
  Erratic and aggressive drivers change speed more often than the majority.

The chi-square compares the headway on a log scale (``OccupancyFeatures.Z``): a headway is a
ratio, so 0.7 s against 1.4 s is as far from the majority as 3 s against 6 s; on the
benchmark's choice cells the logarithm ranks and flags better than the headway in seconds
(docs/results.md, "The chi-square score's features and threshold").

Two strong features rather than many shares: on the benchmark's choice cells every other share
(each headway bin, each acceleration bin, lane changes) added noise to the sum of squares that
outweighed its signal (the same section).

The score of driver i is the squared Mahalanobis distance d2_i = (x_i - mu)^T S^-1 (x_i - mu) of
its features x_i from the majority's, with the location mu and the covariance S estimated by the
minimum covariance determinant (``sklearn.covariance.MinCovDet``): the half of the drivers who
are most alike set them, so that up to half anomalous drivers neither move the centre nor inflate
the spread (from a seeded random 500 of them where there are more, which keeps the cost flat at
scale). For the majority d2 is about chi-square with p degrees of freedom (p features), which
sets the threshold (``solver.thresholds.threshold_chi2``).

Unlike the regret under R_0, which is linear in the occupancy (lowest at the majority's mix is
equally low at any mix of the same states), d2 is quadratic: following closer or further, braking
more or less, all count. d2 is a sum over the features,
d2_i = sum_k (x_i - mu)_k (S^-1 (x_i - mu))_k, which the explanation reports feature by feature.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from solver.discretize import Discretization

FloatArray = NDArray[np.float64]
_MIN_SPREAD = 1e-9  # a feature with less spread over the drivers carries nothing
_MAD_SCALE = 1.4826  # MAD of a normal distribution times this is its standard deviation
_RIDGE = 1e-6  # relative ridge on S: a feature nearly constant over the majority stays invertible
# drivers the location and covariance are estimated from, at most: above 500 rows scikit-learn's
# FastMCD switches to nested subsets at about ten times the cost (0.05 s at 500 rows, 0.6 s at
# 1000, 1.6 s at 5000), while two features are estimated as well from a seeded random 500
_MCD_ROWS = 500
_MIN_HEADWAY = 1e-3  # [s] or [m]: the logarithm's floor (a quantile inside the first bin is > 0)


HEADWAY_QUANTILE = 0.1  # the share of a driver's following time at or below its ``headway q10``
LABELS = ("headway q10", "accelerating or braking")


@dataclass(frozen=True)
class OccupancyFeatures:
    """The features of every driver: ``X`` (N, p) in their own units, one label per column
    (``LABELS``), and the unit of the headway feature ("s" on headway states, "m" on distance
    states)."""

    X: FloatArray  # (N, p)
    labels: tuple[str, ...]  # (p,)
    gap_unit: str

    @property
    def Z(self) -> FloatArray:
        """(N, p) the features as the chi-square compares them: the headway's logarithm."""
        return to_score_space(self.X)


def log_headway(h: FloatArray) -> FloatArray:
    """Headway quantiles [s] (or gaps [m]) on the log scale the chi-square compares them on."""
    return np.log(np.maximum(np.asarray(h, dtype=np.float64), _MIN_HEADWAY))


def to_score_space(X: FloatArray) -> FloatArray:
    """Features (N, p) in their units -> as the chi-square compares them (the first column,
    the headway, on a log scale)."""
    Z = np.array(X, dtype=np.float64, copy=True)
    Z[:, 0] = log_headway(Z[:, 0])
    return Z


def from_score_space(Z: FloatArray) -> FloatArray:
    """The inverse of ``to_score_space`` (the majority's centre in the features' units)."""
    X = np.array(Z, dtype=np.float64, copy=True)
    X[:, 0] = np.exp(X[:, 0])
    return X


def headway_quantile(follow: FloatArray, cuts: tuple[float, ...], q: float) -> FloatArray:
    """(N,) the q-quantile of each row's following samples over the bins [0, c_1), [c_1, c_2),
    ... (N, len(cuts)) counts, linear inside a bin; the top cut where a row has none."""
    edges = np.array((0.0, *cuts))  # the bins' edges; the first bin starts at 0
    total = follow.sum(axis=1)
    cdf = np.cumsum(follow, axis=1) / np.maximum(total, 1.0)[:, None]  # (N, bins)
    out = np.full(follow.shape[0], edges[-1])
    for i in np.flatnonzero(total > 0):
        out[i] = np.interp(q, np.r_[0.0, cdf[i]], edges)
    return out


def marginals(counts: FloatArray, disc: Discretization) -> tuple[FloatArray, FloatArray]:
    """From counts (N, n, m) on ``disc``'s states: the samples (N, bins - 1) per headway (or
    gap) bin while following (the top bin, no leader or too far, left out) and the samples
    (N, 2, acceleration bins) per lane part (keep, change) and acceleration bin."""
    Q = np.asarray(counts, dtype=np.float64)
    N = Q.shape[0]
    n_v, n_dv, n_g = disc.shape
    by_gap = Q.sum(axis=2).reshape(N, n_v * n_dv, n_g).sum(axis=1)  # (N, n_g)
    return by_gap[:, :-1], Q.sum(axis=1).reshape(N, 2, disc.n_accel_bins)


def occupancy_features(counts: FloatArray, disc: Discretization) -> OccupancyFeatures:
    """The features of the module docstring from counts (N, n, m) on ``disc``'s states."""
    follow, acts = marginals(counts, disc)
    q10 = headway_quantile(follow, disc.gap_cuts, HEADWAY_QUANTILE)
    by_accel = acts.sum(axis=1)  # (N, acceleration bins)
    total = np.maximum(by_accel.sum(axis=1), 1.0)
    changing = 1.0 - by_accel[:, disc.n_accel_bins // 2] / total
    unit = "s" if disc.gap_mode == "headway" else "m"
    return OccupancyFeatures(np.column_stack([q10, changing]), LABELS, unit)


@dataclass(frozen=True)
class RobustFit:
    """The majority's location and precision on the informative features, and every driver's d2."""

    d2: FloatArray  # (N,) squared robust Mahalanobis distances
    used: NDArray[np.bool_]  # (p,) the features with spread over the drivers
    location: FloatArray  # (q,) on the used features
    precision: FloatArray  # (q, q) S^-1 on the used features

    @property
    def dof(self) -> int:
        return int(self.used.sum())

    def contributions(self, X: FloatArray) -> FloatArray:
        """(N, p): feature k's part (x - mu)_k (S^-1 (x - mu))_k of d2; 0 on unused features."""
        D = np.asarray(X, dtype=np.float64)[:, self.used] - self.location
        out = np.zeros(np.shape(X), dtype=np.float64)
        out[:, self.used] = D * (D @ self.precision)
        return out


def robust_chi2(X: FloatArray, seed: int = 0) -> RobustFit:
    """Minimum covariance determinant fit of the features X (N, p); d2 of every row."""
    from scipy.stats import median_abs_deviation
    from sklearn.covariance import MinCovDet

    X = np.asarray(X, dtype=np.float64)
    N, p = X.shape
    used = X.std(axis=0) > _MIN_SPREAD
    Z = X[:, used]
    q = Z.shape[1]
    if q == 0 or N < 2:
        return RobustFit(np.zeros(N), used, np.zeros(q), np.zeros((q, q)))
    mcd = None
    if N > q + 1:
        try:
            with warnings.catch_warnings():
                # a support whose covariance is singular is reported as a warning; the ridge
                # below makes the precision finite whatever the support
                warnings.simplefilter("ignore")
                rows = Z
                if N > _MCD_ROWS:
                    pick = np.random.default_rng(seed).choice(N, _MCD_ROWS, replace=False)
                    rows = Z[pick]
                mcd = MinCovDet(random_state=seed).fit(rows)
        except ValueError:  # the support's covariance is exactly 0 (the majority all alike)
            mcd = None
    if mcd is None:  # too few drivers, or too alike, for a covariance: each feature's robust spread
        loc = np.median(Z, axis=0)
        S = np.diag((median_abs_deviation(Z, axis=0) * _MAD_SCALE) ** 2)
    else:
        loc, S = mcd.location_, mcd.covariance_
    var = np.diag(S)
    S = S + np.diag(np.maximum(_MIN_SPREAD**2 - var, 0.0))  # raising the diagonal keeps S positive
    ridge = _RIDGE * max(float(np.trace(S)) / q, _MIN_SPREAD)
    prec = np.linalg.inv(S + ridge * np.eye(q))
    D = Z - loc
    d2 = np.einsum("ij,jk,ik->i", D, prec, D)
    return RobustFit(np.maximum(d2, 0.0), used, np.asarray(loc), prec)
