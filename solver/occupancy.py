"""The robust chi-square score: how far a driver's occupancy lies from the majority's, either way.

A driver's counts Q_i (n, m) (samples per state and action) are summarised by a few shares that
say how it drives (``occupancy_features``):

- its time headway while following: the share of its following samples in each headway bin
  (a sample follows when its headway lies below the top cut; the top bin also holds "no leader");
- its acceleration: the share of its samples in each acceleration bin;
- its lane changes: the share of its samples that change lane.

Shares of one block sum to 1, so one share per block is left out (the middle acceleration bin,
the last headway bin): the rest determine it. The score of driver i is the squared Mahalanobis
distance d2_i = (x_i - mu)^T S^-1 (x_i - mu) of its shares x_i from the majority's, with the
location mu and the covariance S estimated by the minimum covariance determinant
(``sklearn.covariance.MinCovDet``): the half of the drivers whose shares are most alike set them,
so that up to half anomalous drivers neither move the centre nor inflate the spread. For the
majority d2 is about chi-square with p degrees of freedom (p shares), which sets the threshold
(``solver.thresholds.threshold_chi2``).

Unlike the regret under R_0, which is linear in the occupancy (lowest at the majority's mix is
equally low at any mix of the same states), d2 is quadratic: re-weighting the majority's own
states counts as much as reaching others. d2 is a sum over the shares,
d2_i = sum_k (x_i - mu)_k (S^-1 (x_i - mu))_k, which the explanation reports share by share.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from solver.discretize import Discretization

FloatArray = NDArray[np.float64]
_MIN_SPREAD = 1e-9  # a share with less spread over the drivers carries nothing
_MAD_SCALE = 1.4826  # MAD of a normal distribution times this is its standard deviation
_RIDGE = 1e-6  # relative ridge on S: a share nearly constant over the majority stays invertible


@dataclass(frozen=True)
class OccupancyFeatures:
    """The shares of every driver: ``X`` (N, p) and one label per column."""

    X: FloatArray  # (N, p)
    labels: tuple[str, ...]  # (p,)
    samples: FloatArray  # (N, p) the samples each share was counted over


def occupancy_features(counts: FloatArray, disc: Discretization) -> OccupancyFeatures:
    """The shares of the module docstring from counts (N, n, m) on ``disc``'s states."""
    Q = np.asarray(counts, dtype=np.float64)
    N = Q.shape[0]
    n_v, n_dv, n_g = disc.shape
    n_acc = disc.n_accel_bins
    total = np.maximum(Q.sum(axis=(1, 2)), 1.0)  # (N,)
    by_gap = Q.sum(axis=2).reshape(N, n_v * n_dv, n_g).sum(axis=1)  # (N, n_g) samples per bin
    follow = by_gap[:, :-1]  # the top bin: no leader, or too far to follow
    n_follow = np.maximum(follow.sum(axis=1, keepdims=True), 1.0)
    acts = Q.sum(axis=1).reshape(N, 2, n_acc)  # (N, lane part, acceleration part)
    accel = acts.sum(axis=1) / total[:, None]
    lane = acts[:, 1].sum(axis=1) / total
    gap_labels = disc.gap_bin_labels()[:-1]
    acc_labels = disc.accel_bin_labels()
    keep_acc = [k for k in range(n_acc) if k != n_acc // 2]
    X = np.column_stack([(follow / n_follow)[:, :-1], accel[:, keep_acc], lane])
    n_headway = n_g - 2
    samples = np.column_stack(
        [
            np.repeat(n_follow, n_headway, axis=1),
            np.repeat(total[:, None], len(keep_acc) + 1, axis=1),
        ]
    )
    labels = (
        *(f"following at {g}" for g in gap_labels[:-1]),
        *(f"accel {acc_labels[k]}" for k in keep_acc),
        "lane change",
    )
    return OccupancyFeatures(X, labels, samples)


@dataclass(frozen=True)
class RobustFit:
    """The majority's location and precision on the informative shares, and every driver's d2."""

    d2: FloatArray  # (N,) squared robust Mahalanobis distances
    used: NDArray[np.bool_]  # (p,) the shares with spread over the drivers
    location: FloatArray  # (q,) on the used shares
    precision: FloatArray  # (q, q) S^-1 on the used shares

    @property
    def dof(self) -> int:
        return int(self.used.sum())

    def contributions(self, X: FloatArray) -> FloatArray:
        """(N, p): share k's part (x - mu)_k (S^-1 (x - mu))_k of d2; 0 on unused shares."""
        D = np.asarray(X, dtype=np.float64)[:, self.used] - self.location
        out = np.zeros(np.shape(X), dtype=np.float64)
        out[:, self.used] = D * (D @ self.precision)
        return out


def _noise_floor(loc: FloatArray, samples: FloatArray) -> FloatArray:
    """(q,) the variance a share has from counting alone, p (1 - p) / n at the majority's share
    p and the drivers' median count n (p kept within [1/n, 1 - 1/n]): the least spread a share
    can have over drivers who all drive alike."""
    n = np.maximum(np.median(samples, axis=0), 1.0)
    p = np.clip(loc, 1.0 / n, 1.0 - 1.0 / n)
    floor: FloatArray = p * (1.0 - p) / n
    return floor


def robust_chi2(X: FloatArray, samples: FloatArray | None = None, seed: int = 0) -> RobustFit:
    """Minimum covariance determinant fit of the shares X (N, p); d2 of every row. With
    ``samples`` (N, p), the counts behind each share, no share's variance lies below what
    counting alone gives it (``_noise_floor``): a share that the majority's support happens to
    hold constant (a bin its drivers never or always reach) would otherwise make a handful of
    samples there an outlier."""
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
                mcd = MinCovDet(random_state=seed).fit(Z)
        except ValueError:  # the support's covariance is exactly 0 (the majority all alike)
            mcd = None
    if mcd is None:  # too few drivers, or too alike, for a covariance: each share's robust spread
        loc = np.median(Z, axis=0)
        S = np.diag((np.median(np.abs(Z - loc), axis=0) * _MAD_SCALE) ** 2)
    else:
        loc, S = mcd.location_, mcd.covariance_
    var = np.diag(S)
    low = np.full(q, _MIN_SPREAD**2)
    if samples is not None:
        low = np.maximum(low, _noise_floor(loc, np.asarray(samples, np.float64)[:, used]))
    S = S + np.diag(np.maximum(low - var, 0.0))  # raising the diagonal keeps S positive
    ridge = _RIDGE * max(float(np.trace(S)) / q, _MIN_SPREAD)
    prec = np.linalg.inv(S + ridge * np.eye(q))
    D = Z - loc
    d2 = np.einsum("ij,jk,ik->i", D, prec, D)
    return RobustFit(np.maximum(d2, 0.0), used, np.asarray(loc), prec)
