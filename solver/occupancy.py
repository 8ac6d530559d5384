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
- ``action spread``: how mixed its actions are within a state, the entropy of its actions
  given the state [nats] averaged over its samples (``action_spread``; Miller-Madow corrected,
  so that a driver seen briefly in a state does not read as consistent). A driver whose desired
  speed keeps changing mixes braking, keeping and accelerating in every state; in the pool of
  all drivers it looks like the mixture of consistent drivers and no share sets it apart, but
  its own spread does. In the program's terms this is its rationality: a Boltzmann policy of
  a higher temperature.

The chi-square compares the headway on a log scale (``OccupancyFeatures.Z``): a headway is a
ratio, so 0.7 s against 1.4 s is as far from the majority as 3 s against 6 s; on the
benchmark's choice cells the logarithm ranks and flags better than the headway in seconds
(docs/results.md, "The chi-square score's features and threshold").

Two strong features rather than many shares: on the benchmark's choice cells every other share
(each headway bin, each acceleration bin, lane changes) added noise to the sum of squares that
outweighed its signal (the same section).

The score of driver i is d2_i = (x_i - mu)^T S^-1 (x_i - mu) + max(0, z_i)^2: the squared
Mahalanobis distance of its two-sided features x_i (headway, share changing speed) from the
majority's, plus the square of its spread's robust z-score z_i = (spread_i - median) / (1.4826
MAD) where it lies above the majority's (one-sided: a driver more consistent than most is not
anomalous for it). The location mu and covariance S are estimated by the minimum covariance
determinant (``sklearn.covariance.MinCovDet``) of the two-sided features: the half of the
drivers who are most alike set them, so that up to half anomalous drivers neither move the
centre nor inflate the spread (from a seeded random 500 of them where there are more, which
keeps the cost flat at scale). For the majority d2 is about chi-square with p degrees of freedom
(p features, the spread counted as one), which sets the threshold
(``solver.thresholds.threshold_chi2``). On the benchmark's choice cells the spread term lifts
the erratic families' AUC by 0.02-0.05 and the mean F1 from 0.55 to 0.57 (docs/results.md, "The
spread of actions").

Unlike the regret under R_0, which is linear in the occupancy (lowest at the majority's mix is
equally low at any mix of the same states), d2 is quadratic: following closer or further, braking
more or less, all count. d2 is a sum over the features,
d2_i = sum_k (x_i - mu)_k (S^-1 (x_i - mu))_k + max(0, z_i)^2, which the explanation reports
feature by feature.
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
LABELS = ("headway q10", "accelerating or braking", "action spread")
SPREAD = 2  # the column of the one-sided feature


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


def action_spread(counts: FloatArray) -> FloatArray:
    """(N,) the entropy of each driver's actions given its state [nats], averaged over its
    samples, from counts (N, n, m); each state's plug-in entropy gets the Miller-Madow
    correction (k - 1) / (2 n) (k actions seen in n samples), its bias at small n."""
    Q = np.asarray(counts, dtype=np.float64)
    n_s = Q.sum(axis=2)  # (N, n)
    p = Q / np.maximum(n_s, 1.0)[:, :, None]
    plug = -np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0), axis=2)
    k = (Q > 0).sum(axis=2)
    H = plug + np.where(n_s > 0, (k - 1) / (2.0 * np.maximum(n_s, 1.0)), 0.0)
    out: FloatArray = (H * n_s).sum(axis=1) / np.maximum(n_s.sum(axis=1), 1.0)
    return out


def occupancy_features(counts: FloatArray, disc: Discretization) -> OccupancyFeatures:
    """The features of the module docstring from counts (N, n, m) on ``disc``'s states."""
    follow, acts = marginals(counts, disc)
    q10 = headway_quantile(follow, disc.gap_cuts, HEADWAY_QUANTILE)
    by_accel = acts.sum(axis=1)  # (N, acceleration bins)
    total = np.maximum(by_accel.sum(axis=1), 1.0)
    changing = 1.0 - by_accel[:, disc.n_accel_bins // 2] / total
    unit = "s" if disc.gap_mode == "headway" else "m"
    X = np.column_stack([q10, changing, action_spread(counts)])
    return OccupancyFeatures(X, LABELS, unit)


@dataclass(frozen=True)
class RobustFit:
    """The majority's location and precision on the informative two-sided features, the
    robust centre and scale of the one-sided one, and every driver's d2."""

    d2: FloatArray  # (N,) the score: squared robust Mahalanobis distance plus the one-sided term
    used: NDArray[np.bool_]  # (p,) the features with spread over the drivers
    location: FloatArray  # (q,) on the used two-sided features
    precision: FloatArray  # (q, q) S^-1 on the used two-sided features
    one_sided: int | None = None  # the column compared one way (above the majority), if any
    centre: float = 0.0  # its median over the drivers
    scale: float = 0.0  # its robust spread (1.4826 MAD); 0: not used

    @property
    def dof(self) -> int:
        return int(self.used.sum())

    def contributions(self, X: FloatArray) -> FloatArray:
        """(N, p): feature k's part of d2, (x - mu)_k (S^-1 (x - mu))_k for a two-sided one,
        max(0, z)^2 for the one-sided one; 0 on unused features. Rows sum to d2."""
        X = np.asarray(X, dtype=np.float64)
        out = np.zeros(X.shape, dtype=np.float64)
        two = self._two_sided()
        D = X[:, two] - self.location
        out[:, two] = D * (D @ self.precision)
        if self.one_sided is not None and self.used[self.one_sided]:
            z = (X[:, self.one_sided] - self.centre) / self.scale
            out[:, self.one_sided] = np.maximum(z, 0.0) ** 2
        return out

    def _two_sided(self) -> NDArray[np.bool_]:
        two = self.used.copy()
        if self.one_sided is not None:
            two[self.one_sided] = False
        return two


def robust_chi2(X: FloatArray, seed: int = 0, one_sided: int | None = None) -> RobustFit:
    """The score of the module docstring of the features X (N, p): the minimum covariance
    determinant fit of the two-sided columns, and the robust z-score of column ``one_sided``
    (None: every column two-sided), counted above the drivers' median only."""
    from scipy.stats import median_abs_deviation

    X = np.asarray(X, dtype=np.float64)
    N, p = X.shape
    used = X.std(axis=0) > _MIN_SPREAD if N else np.zeros(p, dtype=bool)
    centre = scale = 0.0
    if one_sided is not None and used[one_sided]:
        col = X[:, one_sided]
        centre = float(np.median(col))
        scale = float(median_abs_deviation(col)) * _MAD_SCALE
        used[one_sided] = scale > _MIN_SPREAD  # a majority all alike: the term says nothing
    two = used.copy()
    if one_sided is not None:
        two[one_sided] = False
    loc, prec = _mcd(X[:, two], seed)
    fit = RobustFit(np.zeros(N), used, loc, prec, one_sided, centre, max(scale, _MIN_SPREAD))
    d2 = fit.contributions(X).sum(axis=1) if N else np.zeros(0)
    return RobustFit(np.maximum(d2, 0.0), used, loc, prec, one_sided, fit.centre, fit.scale)


def _mcd(Z: FloatArray, seed: int) -> tuple[FloatArray, FloatArray]:
    """The location (q,) and precision (q, q) of the rows of Z (N, q) by the minimum covariance
    determinant (from a seeded random ``_MCD_ROWS`` of them where there are more); each
    column's median and robust spread where there are too few rows, or they are too alike."""
    from scipy.stats import median_abs_deviation
    from sklearn.covariance import MinCovDet

    N, q = Z.shape
    if q == 0 or N < 2:
        return np.zeros(q), np.zeros((q, q))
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
    return np.asarray(loc, dtype=np.float64), np.linalg.inv(S + ridge * np.eye(q))
