"""Baseline detectors of case study B: the paper's NC1-NC4, k-Shape, kernel k-means, and the
detectors a practitioner would try first. Every one is seeded. Label functions return (N,) int,
1 = anomalous; score functions ``(tracks, seed) -> (N,) float`` return larger = more anomalous.

Labels:

- NC1 all normal, NC2 all anomalous, NC3 a fair coin, NC4 anomalous with probability r_a.
- k-Shape and kernel k-means (tslearn) cluster the raw trajectories (speed, acceleration, gap,
  relative speed) resampled to a common length (KShape refuses NaN-padded series); two clusters,
  the larger is normal.
- IsolationForest (scikit-learn, default contamination "auto") on per-agent summary statistics:
  median gap, mean speed, lane changes per minute, acceleration spread (standard deviation).

Scores:

- ``isolation_forest_scores``: the same forest's -score_samples (its labels are the scores above
  0.5, the "auto" offset).
- ``occupancy_distance_scores``: L1 distance of the driver's share of samples per MDP state to
  the element-wise median of all drivers' shares.
- ``streaming_scores``: Half-Space Trees (PySAD) on per-sample features streamed in time order
  across all vehicles, as a live feed arrives; a vehicle's mean sample score.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.tracks import AgentTrack
from solver.discretize import Discretization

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


def accel_of(tr: AgentTrack) -> FloatArray:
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
        cols = np.stack([tr.speed_mps, accel_of(tr), gap, dv], axis=1)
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
        acc = accel_of(tr)
        out[i] = [
            float(np.median(gap)) if gap.size else NO_LEADER_GAP_M,
            float(np.mean(tr.speed_mps)) if tr.speed_mps.size else 0.0,
            changes / duration_min,
            float(np.std(acc)) if acc.size else 0.0,
        ]
    return out


def _isolation_forest_fit(tracks: list[AgentTrack], seed: int) -> tuple[Any, FloatArray]:
    """The fitted IsolationForest (default settings, contamination "auto") and its input (N, 4)."""
    from sklearn.ensemble import IsolationForest

    X = summary_statistics(tracks)
    return IsolationForest(random_state=seed).fit(X), X


def isolation_forest(tracks: list[AgentTrack], seed: int) -> IntArray:
    """IsolationForest (default settings, contamination "auto") on the summary statistics."""
    forest, X = _isolation_forest_fit(tracks, seed)
    out: IntArray = (np.asarray(forest.predict(X)) == -1).astype(np.int64)
    return out


def isolation_forest_scores(tracks: list[AgentTrack], seed: int) -> FloatArray:
    """The forest of ``isolation_forest``: -score_samples (N,), in (0, 1]; larger = more isolated.

    ``isolation_forest`` labels exactly the agents scoring above 0.5 (the "auto" offset).
    """
    if not tracks:
        return np.zeros(0)
    forest, X = _isolation_forest_fit(tracks, seed)
    out: FloatArray = -np.asarray(forest.score_samples(X), dtype=np.float64)
    return out


def occupancy(tracks: list[AgentTrack], disc: Discretization | None = None) -> FloatArray:
    """Each agent's share of samples per MDP state (N, n_states); rows of empty tracks are 0.

    States as the pipeline reads them (``Discretization.states`` on speed, leader speed, gap).
    """
    disc = disc or Discretization()
    out = np.zeros((len(tracks), disc.n_states))
    for i, tr in enumerate(tracks):
        if len(tr):
            s = disc.states(tr.speed_mps, tr.leader_speed_mps, tr.gap_m)
            out[i] = np.bincount(s, minlength=disc.n_states) / s.size
    return out


def occupancy_distance_scores(
    tracks: list[AgentTrack], seed: int, disc: Discretization | None = None
) -> FloatArray:
    """L1 distance (N,), in [0, 2], of each agent's occupancy to the element-wise median of the
    occupancies of the agents with samples (``disc``: the paper's 27 states by default).

    Agents without samples score 0. Deterministic: ``seed`` is unused (the common signature).
    """
    H = occupancy(tracks, disc)  # (N, n)
    seen = np.array([len(tr) > 0 for tr in tracks], dtype=bool)
    if not seen.any():
        return np.zeros(len(tracks))
    median = np.median(H[seen], axis=0)  # (n,)
    out: FloatArray = np.where(seen, np.abs(H - median).sum(axis=1), 0.0)
    return out


STREAM_GAP_CAP_M = 200.0  # gaps are clipped here; "no leader" reads as this gap plus a flag
STREAM_WINDOW = 1000  # Half-Space Trees window: 20 s of a 50-vehicle feed at 1 Hz [samples]
_BINARY = np.array([False, False, False, True, False, True])  # the 0/1 features


def sample_features(tr: AgentTrack) -> FloatArray:
    """Per sample (T, 6): speed [m/s], acceleration [m/s^2] (recorded, else the backward speed
    difference), gap clipped at ``STREAM_GAP_CAP_M`` [m], no-leader flag, leader - ego speed
    [m/s] (0 without a leader), lane change since the previous sample (0/1)."""
    if not len(tr):
        return np.zeros((0, 6))
    no_leader = np.isnan(tr.gap_m) | np.isnan(tr.leader_speed_mps)
    gap = np.where(no_leader, STREAM_GAP_CAP_M, np.minimum(tr.gap_m, STREAM_GAP_CAP_M))
    dv = np.where(no_leader, 0.0, tr.leader_speed_mps - tr.speed_mps)
    change = np.zeros(len(tr))
    change[1:] = tr.lane[1:] != tr.lane[:-1]
    return np.stack([tr.speed_mps, accel_of(tr), gap, no_leader, dv, change], axis=1)


def _feed(tracks: list[AgentTrack]) -> tuple[FloatArray, IntArray]:
    """Every sample as a live feed delivers it: in time order, ties in track order. The features
    (K, 6) and each row's track index (K,)."""
    X = np.concatenate([np.zeros((0, 6))] + [sample_features(tr) for tr in tracks])
    owner = np.repeat(np.arange(len(tracks), dtype=np.int64), [len(tr) for tr in tracks])
    t = np.concatenate([np.zeros(0)] + [tr.t_s for tr in tracks])
    order = np.lexsort((owner, t))
    return X[order], owner[order]


def streaming_scores(tracks: list[AgentTrack], seed: int, every: int = 1) -> FloatArray:
    """Half-Space Trees (PySAD; 25 trees of depth 15, window ``STREAM_WINDOW``) on the samples'
    ``sample_features`` streamed in time order across all vehicles, test-then-train; a vehicle's
    score (N,) is the mean of its samples' scores (larger = more anomalous).

    The trees' feature ranges come from the stream's first window, as a live detector would
    calibrate (the 0/1 features span [0, 1]); PySAD's own scalers normalise each instance across
    its features, which would mix metres with m/s. ``every`` > 1 streams only every every-th
    sample of the feed; not needed at the case-B size (50 vehicles x 600 samples: 3-5 s on
    one core). Vehicles without a streamed sample score the lowest of the others.
    """
    from pysad.models import HalfSpaceTrees
    from pysad.utils import get_minmax_array

    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    X, owner = _feed(tracks)
    X, owner = X[::every], owner[::every]
    if X.shape[0] == 0:
        return np.zeros(len(tracks))
    lo, hi = get_minmax_array(X[:STREAM_WINDOW])
    lo, hi = np.where(_BINARY, 0.0, lo), np.where(_BINARY, 1.0, hi)
    hst = HalfSpaceTrees(  # type: ignore[no-untyped-call]
        lo, hi, window_size=STREAM_WINDOW, random_state=seed
    )
    s = np.array([hst.fit_score_partial(x) for x in X])  # type: ignore[no-untyped-call]
    count = np.bincount(owner, minlength=len(tracks))
    mean = np.bincount(owner, weights=s, minlength=len(tracks)) / np.maximum(count, 1)
    out: FloatArray = np.where(count > 0, mean, mean[count > 0].min())
    return out


CLUSTERING: dict[str, Callable[[list[AgentTrack], int], IntArray]] = {
    "k-Shape": kshape,
    "KKM": kernel_kmeans,
    "IsolationForest": isolation_forest,
}
