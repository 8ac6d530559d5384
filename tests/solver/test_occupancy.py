"""solver.occupancy and threshold_chi2: the robust chi-square score of the drivers' features."""

from __future__ import annotations

import numpy as np
from scipy import stats

from solver.discretize import Discretization
from solver.occupancy import SPREAD, action_spread, occupancy_features, robust_chi2
from solver.thresholds import threshold_chi2

DISC = Discretization(speed_cuts_mps=(), gap_mode="headway", headway_cuts_s=(1.0, 2.0, 3.0))


def _counts(rng: np.random.Generator, headway_p: list[float], n: int, T: int = 300) -> np.ndarray:
    """Counts (n, 12, 6) of drivers following at the headway bins with shares ``headway_p``
    (the top bin: free), actions drawn around "hold"."""
    Q = np.zeros((n, DISC.n_states, DISC.n_actions))
    for i in range(n):
        g = rng.choice(4, size=T, p=headway_p)
        dv = rng.choice(3, size=T, p=[0.2, 0.6, 0.2])
        a = rng.choice(6, size=T, p=[0.15, 0.66, 0.15, 0.01, 0.02, 0.01])
        np.add.at(Q[i], (dv * 4 + g, a), 1)
    return Q


def test_the_features_are_the_short_headway_quantile_and_the_share_changing_speed() -> None:
    Q = np.zeros((1, DISC.n_states, DISC.n_actions))
    Q[0, 0 * 4 + 0, 1] = 6  # dv<-4, thw<1, hold, keep lane
    Q[0, 1 * 4 + 2, 0] = 3  # dv-4..4, thw2..3, brake
    Q[0, 1 * 4 + 3, 5] = 1  # free, speed up, change lane
    f = occupancy_features(Q, DISC)
    assert f.labels == ("headway q10", "accelerating or braking", "action spread")
    assert f.gap_unit == "s"
    # following: 9 samples, 6 of them in [0, 1) s: the 10th percentile lies 0.1 / (6/9) of
    # the way into that bin; 4 of the 10 samples brake or speed up; one action per state
    np.testing.assert_allclose(f.X[0], [0.1 / (6 / 9), 0.4, 0.0])


def test_the_spread_is_the_entropy_of_actions_within_a_state_with_its_small_sample_bias() -> None:
    Q = np.zeros((2, DISC.n_states, DISC.n_actions))
    Q[0, 5, [0, 1]] = [5, 5]  # one state, two actions half and half
    Q[1, 5, [0, 1]] = [1, 1]  # the same mix seen twice
    H = action_spread(Q)
    # plug-in log 2, plus Miller-Madow (k - 1) / (2 n): 1 / 20 and 1 / 4
    np.testing.assert_allclose(H, [np.log(2) + 0.05, np.log(2) + 0.25])


def test_drivers_who_mix_their_actions_stand_out_one_way_only(rng: np.random.Generator) -> None:
    """Erratic drivers (every action in every state) score on the spread; drivers more
    consistent than the majority (one action only) do not."""
    normal = _counts(rng, [0.2, 0.5, 0.2, 0.1], 60)
    erratic = np.zeros((8, DISC.n_states, DISC.n_actions))
    for i in range(8):
        s = rng.choice(DISC.n_states, size=300)
        np.add.at(erratic[i], (s, rng.choice([0, 1, 2], size=300)), 1)
    steady = normal[:5].sum(axis=2, keepdims=True) * np.eye(DISC.n_actions)[1][None, None, :]
    f = occupancy_features(np.vstack([normal, erratic, steady]), DISC)
    fit = robust_chi2(f.Z, one_sided=SPREAD)
    part = fit.contributions(f.Z)[:, SPREAD]
    assert part[60:68].min() > part[:60].max()  # above every ordinary driver's
    assert (part[68:] == 0.0).all()  # below it: no part of the score
    np.testing.assert_allclose(fit.contributions(f.Z).sum(axis=1), fit.d2, rtol=1e-10)


def test_a_driver_who_never_follows_reads_as_the_top_cut() -> None:
    Q = np.zeros((2, DISC.n_states, DISC.n_actions))
    Q[0, 1 * 4 + 3, 1] = 10  # free driving only
    Q[1, 1 * 4 + 1, 1] = 10  # following at 1-2 s only
    f = occupancy_features(Q, DISC)
    np.testing.assert_allclose(f.X[:, 0], [3.0, 1.1])
    assert f.X[0, 1] == 0.0


def test_drivers_who_only_reweight_the_majoritys_states_stand_out(
    rng: np.random.Generator,
) -> None:
    normal = _counts(rng, [0.2, 0.5, 0.2, 0.1], 60)
    # the same states as the majority, at another mix: the regret's blind spot
    reweight = _counts(rng, [0.05, 0.25, 0.6, 0.1], 10)
    f = occupancy_features(np.vstack([normal, reweight]), DISC)
    fit = robust_chi2(f.X)
    y = np.r_[np.zeros(60), np.ones(10)]
    order = np.argsort(-fit.d2)
    assert set(order[:10]) == set(np.flatnonzero(y))
    thr = threshold_chi2(fit.d2, fit.dof)
    assert (fit.d2[y == 1] > thr).all() and (fit.d2[y == 0] > thr).sum() <= 3


def test_contributions_sum_to_the_score(rng: np.random.Generator) -> None:
    f = occupancy_features(_counts(rng, [0.2, 0.5, 0.2, 0.1], 40), DISC)
    fit = robust_chi2(f.X)
    np.testing.assert_allclose(fit.contributions(f.X).sum(axis=1), fit.d2, rtol=1e-10)


def test_a_feature_without_spread_is_left_out_and_few_drivers_still_score() -> None:
    X = np.array([[0.1, 0.5], [0.2, 0.5], [0.15, 0.5], [0.9, 0.5]])
    fit = robust_chi2(X)  # 4 drivers, 1 informative feature: the robust spread per feature
    assert fit.dof == 1 and fit.used.tolist() == [True, False]
    assert robust_chi2(X, one_sided=1).dof == 1  # a one-sided feature without spread too
    assert int(np.argmax(fit.d2)) == 3
    same = robust_chi2(np.ones((5, 3)))
    assert same.dof == 0 and np.all(same.d2 == 0) and threshold_chi2(same.d2, 0) == 0.0


def test_the_threshold_is_the_majoritys_cut_of_the_cube_roots(rng: np.random.Generator) -> None:
    normal = stats.chi2.rvs(2, size=80, random_state=1)
    far = stats.chi2.rvs(2, size=20, random_state=2) + 60.0
    thr = threshold_chi2(np.r_[normal, far], 2)
    assert normal.max() < thr < far.min()  # the gap between the groups
    # nobody anomalous: the split finds two groups anyway, the law keeps the flags to its tail
    assert (normal > threshold_chi2(normal, 2)).sum() <= 8
    law = stats.chi2.ppf(0.95, 2) * np.median(normal) / stats.chi2.ppf(0.5, 2)
    assert threshold_chi2(normal, 2) >= law
    assert threshold_chi2(np.zeros(3), 0) == 0.0


def test_thousands_of_drivers_are_scored_from_a_seeded_subset_as_well() -> None:
    """Above 500 drivers the majority is estimated from a seeded random 500 of them: the same
    drivers stand out, the same seed gives the same scores, and nobody is left unscored."""
    rng = np.random.default_rng(4)
    X = rng.normal([1.5, 0.2], [0.1, 0.03], size=(3000, 2))
    X[:600] = rng.normal([0.9, 0.4], [0.1, 0.03], size=(600, 2))  # 20 % tailgating and jerky
    fit = robust_chi2(X)
    assert np.array_equal(fit.d2, robust_chi2(X).d2)
    assert fit.d2.shape == (3000,)
    flagged = fit.d2 > threshold_chi2(fit.d2, fit.dof)
    assert flagged[:600].mean() > 0.99 and flagged[600:].mean() < 0.05
    assert np.allclose(fit.location, [1.5, 0.2], atol=0.02)
