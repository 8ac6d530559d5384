"""Baseline detectors of case study B: the paper's NC1-NC4, k-Shape, kernel k-means, and the
IsolationForest a practitioner would try first. Every one returns labels (N,) int, 1 = anomalous,
and is seeded.

- NC1 all normal, NC2 all anomalous, NC3 a fair coin, NC4 anomalous with probability r_a.
- k-Shape and kernel k-means (tslearn) cluster the raw trajectories (speed, acceleration, gap,
  relative speed) resampled to a common length (KShape refuses NaN-padded series); two clusters,
  the larger is normal.
- IsolationForest (scikit-learn, default contamination "auto") on per-agent summary statistics:
  median gap, mean speed, lane changes per minute, acceleration spread (standard deviation).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from tas.io import AgentTrack

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]

NO_LEADER_GAP_M = 150.0  # gap used for "no leader" in the raw series and the statistics
SERIES_LENGTH = 64


def nc1(n: int, rng: np.random.Generator, r_a: float) -> IntArray:
    return np.zeros(n, dtype=np.int64)


def nc2(n: int, rng: np.random.Generator, r_a: float) -> IntArray:
    return np.ones(n, dtype=np.int64)


def nc3(n: int, rng: np.random.Generator, r_a: float) -> IntArray:
    return (rng.random(n) < 0.5).astype(np.int64)


def nc4(n: int, rng: np.random.Generator, r_a: float) -> IntArray:
    return (rng.random(n) < r_a).astype(np.int64)


NAIVE: dict[str, Callable[[int, np.random.Generator, float], IntArray]] = {
    "NC1": nc1,
    "NC2": nc2,
    "NC3": nc3,
    "NC4": nc4,
}


def _accel(tr: AgentTrack) -> FloatArray:
    """Acceleration per sample [m/s^2]: the recorded one, else the backward speed difference."""
    acc = tr.accel_mps2.copy()
    if tr.t_s.size >= 2:
        d = np.diff(tr.speed_mps) / np.diff(tr.t_s)
        derived = np.concatenate([[d[0]], d])
    else:
        derived = np.zeros(tr.t_s.size)
    return np.where(np.isnan(acc), derived, acc)


def raw_series(tracks: list[AgentTrack], length: int = SERIES_LENGTH) -> FloatArray:
    """Trajectories as (N, length, 4) series: speed, accel, gap, leader - ego speed.

    Each track is resampled by linear interpolation over its sample index to ``length`` points.
    """
    out = np.empty((len(tracks), length, 4))
    for i, tr in enumerate(tracks):
        gap = np.where(np.isnan(tr.gap_m), NO_LEADER_GAP_M, np.minimum(tr.gap_m, NO_LEADER_GAP_M))
        dv = np.where(np.isnan(tr.leader_speed_mps), 0.0, tr.leader_speed_mps - tr.speed_mps)
        cols = np.stack([tr.speed_mps, _accel(tr), gap, dv], axis=1)
        k = max(tr.t_s.size, 1)
        x = np.linspace(0.0, k - 1.0, length)
        src = np.arange(k, dtype=np.float64)
        if tr.t_s.size == 0:
            cols = np.zeros((1, 4))
        out[i] = np.stack([np.interp(x, src, cols[:, j]) for j in range(4)], axis=1)
    return out


def _larger_is_normal(assign: IntArray) -> IntArray:
    counts = np.bincount(assign, minlength=2)
    normal = int(np.argmax(counts))  # ties: cluster 0 is normal
    out: IntArray = (assign != normal).astype(np.int64)
    return out


def _standardise(X: FloatArray) -> FloatArray:
    """Per-feature z-score over all agents and times (keeps differences in level between agents)."""
    mu = X.mean(axis=(0, 1), keepdims=True)
    sd = X.std(axis=(0, 1), keepdims=True)
    z: FloatArray = (X - mu) / np.where(sd > 0, sd, 1.0)
    return z


def kshape(tracks: list[AgentTrack], seed: int) -> IntArray:
    """k-Shape (2 clusters) on the resampled raw trajectories; larger cluster = normal."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tslearn warns at import about optional h5py
        from tslearn.clustering import KShape

        X = _standardise(raw_series(tracks))
        assign = KShape(n_clusters=2, random_state=seed, n_init=1, max_iter=50).fit_predict(X)
    return _larger_is_normal(np.asarray(assign, dtype=np.int64))


def kernel_kmeans(tracks: list[AgentTrack], seed: int) -> IntArray:
    """Kernel k-means (GAK kernel, 2 clusters) on the resampled raw trajectories."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from tslearn.clustering import KernelKMeans

        X = _standardise(raw_series(tracks, length=32))
        km = KernelKMeans(n_clusters=2, kernel="gak", random_state=seed, n_init=3)
        assign = km.fit_predict(X)
    return _larger_is_normal(np.asarray(assign, dtype=np.int64))


def summary_statistics(tracks: list[AgentTrack]) -> FloatArray:
    """Per agent: median gap [m], mean speed [m/s], lane changes per minute, accel std [m/s^2].

    Shape (N, 4). Samples without a leader count as gap ``NO_LEADER_GAP_M``.
    """
    out = np.empty((len(tracks), 4))
    for i, tr in enumerate(tracks):
        gap = np.where(np.isnan(tr.gap_m), NO_LEADER_GAP_M, np.minimum(tr.gap_m, NO_LEADER_GAP_M))
        duration_min = max(float(tr.t_s[-1] - tr.t_s[0]), 1.0) / 60.0 if tr.t_s.size else 1.0
        changes = float(np.sum(tr.lane[1:] != tr.lane[:-1]))
        acc = _accel(tr)
        out[i] = [
            float(np.median(gap)) if gap.size else NO_LEADER_GAP_M,
            float(np.mean(tr.speed_mps)) if tr.speed_mps.size else 0.0,
            changes / duration_min,
            float(np.std(acc)) if acc.size else 0.0,
        ]
    return out


def isolation_forest(tracks: list[AgentTrack], seed: int) -> IntArray:
    """IsolationForest (default settings, contamination "auto") on the summary statistics."""
    from sklearn.ensemble import IsolationForest

    X = summary_statistics(tracks)
    pred = IsolationForest(random_state=seed).fit_predict(X)
    out: IntArray = (np.asarray(pred) == -1).astype(np.int64)
    return out


CLUSTERING: dict[str, Callable[[list[AgentTrack], int], IntArray]] = {
    "k-Shape": kshape,
    "KKM": kernel_kmeans,
    "IsolationForest": isolation_forest,
}


def accuracy_f1(y_true: IntArray, y_pred: IntArray) -> tuple[float, float]:
    """Accuracy and F1 of the anomalous class (F1 = 0 when nothing is predicted or present)."""
    y_true = np.asarray(y_true, dtype=bool)
    y_pred = np.asarray(y_pred, dtype=bool)
    acc = float(np.mean(y_true == y_pred)) if y_true.size else 0.0
    tp = float(np.sum(y_true & y_pred))
    denom = float(np.sum(y_true) + np.sum(y_pred))
    return acc, (2.0 * tp / denom) if denom > 0 else 0.0
