"""JointIRLDetector: learn R_0 and every agent's R_i jointly, flag agents far from R_0.

Estimator shape (scikit-learn / PyOD): ``__init__`` stores hyperparameters; ``fit`` solves the
joint program of ``solver.program`` and sets ``r0_``, ``rewards_``, ``scores_``, ``threshold_``,
``labels_``, ``slack_``, ``solve_``; ``predict`` re-thresholds the stored scores.

``JointIRLDetector()`` is the project's configuration (docs/case-b.md, "The ladder"): the
regret under R_0 as the detection measure, shared action costs in the reward, a margin of
0.01, the unvisited-state rows for every action and the majority-dwelling term, thresholded
by the regret's automatic rule. ``PAPER`` holds the settings that differ in the paper's
configuration (its distance d(R_0, R_i), no action costs, margin 0.001, the mean unvisited
row, no dwelling term); ``JointIRLDetector.paper(**params)`` builds it. The few switches that
only experiments and tests turn (the paper's program as printed, slack price, block
merging) are one ``solver.formulation.Formulation``, whose docstring says how the printed
formulation fails on real data and how each of its fields handles that.

Beyond the paper (``unvisited="mean"`` in ``PAPER``, "all" by default; ``"free"`` gives the
printed P_relax): in the partial form V_k is free off the visited states, so an agent can
justify any action by claiming its alternatives lead to worthless unvisited states, and
anomalies hide behind R_0. Rows V_k(s) >= R_0(s) + gamma (P^a V_k)(s) off S_k (the Bellman
inequality that the optimal value of the paper's R_k = R_0 there satisfies; "mean": once with
the actions' average row, "all": for every action) close that door; see
``solver.program.unvisited_rows`` and docs/solver.md for the measured effect.

Beyond the paper, for data whose drivers "keep" nearly everywhere (case study B):

- ``action_cost=True``: shared action costs c_a >= 0 (c of the formulation's ``null_action``
  = 0) in the reward, R(s) - c_a; without them a policy that keeps speed and lane in every
  visited state is explained by no state reward, so every agent needs margin slack
  (measured: 50 of 50 in a SUMO pool) and the rewards say nothing. See ``solver.program``.
- ``score="regret"``: the detection measure is the regret under R_0 (``solver.mdp.regret``),
  the reward per step that agent i forgoes, by the majority's reward, by where it spends its
  time (the dwelling regret) and by what it does there (the action regret), divided by R_0's
  range; it needs ``fit(..., counts=...)`` (samples per agent, state and action). Where two
  kinds of drivers take the same argmax actions in the states they share but settle in
  different states, or take the same actions at other rates (the distance cannot see either:
  both are explained by the same reward), the regret does. The automatic threshold is then
  ``solver.thresholds.threshold_regret``. ``distances_`` keeps d(R_0, R_i) and ``regret_``
  the signed regret (whenever counts are given).
- ``score="chi2"`` (the default): the detection measure is the robust chi-square of each
  agent's driving features (``solver.occupancy``: the short end of its time headway while
  following and how often it accelerates or brakes, against the majority's minimum covariance
  determinant centre, and how mixed its actions are within a state, above the majority's).
  Two-sided, where the regret is linear in the occupancy; it needs
  ``fit(..., counts=..., disc=...)``. The automatic threshold is
  ``solver.thresholds.threshold_chi2``; ``features_`` and ``chi2_`` keep the features and the
  robust fit (``regret_`` is still set), and R_0 and the R_i are learned as for any score.
- ``dwell_weight`` > 0: the majority-dwelling term (``solver.program``): R_0 makes the
  states where the majority dwells (given to ``fit``, or ``majority_dwelling``) its peaks.

The reward that is reported (whenever ``fit`` gets counts): the program's R_0 has no scale and
is nearly constant where the majority's actions are explained by the action costs, so after the
flags ``majority_reward_`` refines it (``solver.soft_policy.fit_soft_reward``) into the reward
whose soft-optimal policy best predicts the actions of the agents not flagged (the maximum
causal entropy model, in nats, with the same states, P and gamma), and ``agent_rewards_`` gives
every agent's reward as its departure from that one (``individual_rewards``: one Newton step
of its own likelihood from R_0, pulled toward R_0 by ``AGENT_REWARD_LAM``). These are what
``tas detect``, the service and the explanations report as R_0 and R_i: a flagged driver's
departure says which states it values above or below the majority, and R_0's soft policy is
what the majority does in each state. ``r0_`` and ``rewards_`` stay the program's solution.

The distance is L1 in the full form (every agent visits every state, the paper's Problem 1)
and L-infinity on the visited states in the partial one (P_relax). ``threshold`` is "auto"
(the rule of the score: ``threshold_auto``, ``threshold_regret`` or ``threshold_chi2``), a
number (the paper's eps) or a ``solver.thresholds.Contamination`` (the share to flag).

Agents that visited no state carry no information: they are left out of the program and get
score 0, slack 0 and R_0 as reward.

How the program is solved (``solver``): "auto" decomposes an LP with at least
``BENDERS_MIN_BLOCKS`` blocks (``solver.decompose.BendersSolver``, ``solve_.solver ==
"benders"``) and solves smaller ones, and the MILP, in one piece (interior point cold, dual
simplex warm); "benders", "ipm", "simplex" force one. See ``use_benders`` and docs/solver.md.
``placement`` (``solver.placement.Placement``, e.g. ``solver.ray_batches.RayPlacement`` on a
connected Ray cluster; the caller's, never closed here) runs the decomposition's batches on
its workers; None: in this process.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Mapping
from dataclasses import replace
from types import MappingProxyType
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray

from solver.decompose import BendersSolver
from solver.discretize import Discretization
from solver.extract import extract
from solver.fit_inputs import Blocks, FitInputs, agent_blocks, fit_inputs
from solver.formulation import Formulation
from solver.highs import SOLVERS, HighsSession
from solver.mdp import regret
from solver.occupancy import (
    SPREAD,
    OccupancyFeatures,
    RobustFit,
    occupancy_features,
    robust_chi2,
)
from solver.placement import Placement
from solver.program import LinearProgram, ProgramOptions, build_program
from solver.result import SolveFailedError, SolveInfo
from solver.soft_policy import IndividualRewards, SoftReward, fit_soft_reward, individual_rewards
from solver.thresholds import (
    Contamination,
    Threshold,
    check_threshold,
    threshold_auto,
    threshold_chi2,
    threshold_contamination,
    threshold_eps,
    threshold_regret,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

PAPER_BETA = 0.001  # see docs/solver.md: larger margins leave common case-A policies unexplained
# The paper's configuration: the settings in which it differs from JointIRLDetector()
PAPER: Mapping[str, Any] = MappingProxyType(
    {
        "score": "distance",
        "action_cost": False,
        "beta": PAPER_BETA,
        "unvisited": "mean",
        "dwell_weight": 0.0,
    }
)
FIT_SOLVERS: tuple[str, ...] = (*SOLVERS, "benders")
# solver="auto" decomposes (solver.decompose) an LP with at least this many blocks; below it
# the one-piece interior point is as fast (docs/solver.md, "Decomposition")
BENDERS_MIN_BLOCKS = 100
# the pull of an agent's reward toward the majority's soft reward (``individual_rewards``): a
# prior of 1 nat on each state's departure, so that a state seen a few times moves R_i little
AGENT_REWARD_LAM = 1.0


def use_benders(solver: str, lp: LinearProgram) -> bool:
    """The one rule for the decomposition: asked for, or "auto" on an LP (not the MILP) with
    at least ``BENDERS_MIN_BLOCKS`` blocks."""
    if lp.is_mip:
        return False
    return solver == "benders" or (solver == "auto" and lp.layout.K >= BENDERS_MIN_BLOCKS)


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name}: must be one of {allowed}, got {value!r}")


def majority_dwelling(occupancy: FloatArray, max_iter: int = 50) -> FloatArray:
    """The majority's share of time per state (n,), summing to 1.

    Each agent's occupancy becomes its share of samples per state; the shares are split into
    two clusters by 2-medians under the L1 distance (Lloyd iterations from the coordinate-wise
    median and the agent farthest from it; centres are coordinate-wise medians), and the
    centre of the larger cluster is the answer. Agents without samples are ignored.

    Why not the coordinate-wise median alone: with 40 % of the agents settling in one state
    and the majority spread over several, the median of each state's shares lies at the top of
    the majority's spread, and the minority's state gets as much weight as the majority's
    (measured on case B, docs/case-b.md). Two clusters keep the groups apart; when there is no
    minority the larger part of the one group is still where most agents dwell.
    """
    occ = np.asarray(occupancy, dtype=np.float64)
    tot = occ.sum(axis=1)
    share = occ[tot > 0] / tot[tot > 0, None]
    n = occ.shape[1]
    if share.shape[0] == 0:
        return np.full(n, 1.0 / n)
    med = np.median(share, axis=0)
    far = share[int(np.argmax(np.abs(share - med).sum(axis=1)))]
    centres = np.stack([med, far])
    labels = np.full(share.shape[0], -1)
    for _ in range(max_iter):
        dist = np.abs(share[:, None, :] - centres[None, :, :]).sum(axis=2)  # (N, 2)
        new = np.argmin(dist, axis=1)  # ties go to the first centre
        if np.array_equal(new, labels):
            break
        labels = new
        for j in (0, 1):
            if np.any(labels == j):
                centres[j] = np.median(share[labels == j], axis=0)
    big = int(np.bincount(labels, minlength=2).argmax())
    out = centres[big]
    if out.sum() <= 0:  # the cluster shares no state with half of its agents: its mean share
        out = share[labels == big].mean(axis=0)
    result: FloatArray = out / out.sum()
    return result


class JointIRLDetector:
    """Outlier-robust joint IRL (the paper's MILP / its LP relaxation) as an anomaly detector.

    Fitted attributes (N agents, n states): ``r0_`` (n,) R_0; ``rewards_`` (N, n) R_i on the
    visited states, R_0 elsewhere; ``extended_rewards_`` (N, n) R_i completed off the visited
    states so that policy iteration returns pi_i on them; ``values_`` (N, n) V_i (NaN for
    agents without visits); ``beta_`` (n,) the margins; ``x_`` (N,) the outlier indicators;
    ``scores_`` (N,) the detection measure (``score``: the normalised distances, the regret
    clipped at 0, or the robust chi-square), ``score_scale_`` the distances' divisor;
    ``distances_`` (N,) the normalised distances; ``regret_`` (N,) the signed regret (only
    when ``fit`` got counts); ``action_costs_`` (m,) the shared action costs (zeros without
    ``action_cost``); ``threshold_``; ``labels_`` (N,) 1 = anomalous; ``slack_`` (N,)
    elastic margin slack; ``solve_`` SolveInfo; ``problem_`` and ``distance_`` as resolved;
    ``metric_`` the contract's name of what ``scores_`` measure; ``block_of_`` (N,) each
    agent's block in the program (-1: no visits); ``dwelling_`` (n,) the majority's dwelling
    the term used (given to ``fit`` or estimated), None without it; ``majority_reward_`` the
    majority's soft reward (``solver.soft_policy.SoftReward``: ``r0`` (n,), ``policy`` (n, m))
    and ``agent_rewards_`` every agent's departure from it (``IndividualRewards``: ``R``
    (N, n)), both None without counts.
    """

    def __init__(
        self,
        *,
        gamma: float = 0.9,
        lam: float = 10.0,
        beta: float = 0.01,  # the margin (PAPER: 0.001)
        score: str = "chi2",  # "chi2" | "regret" | "distance" (the paper's)
        threshold: Threshold = "auto",
        action_cost: bool = True,
        unvisited: str = "all",  # "free" (the paper's P_relax) | "mean" | "all"
        dwell_weight: float = 1000.0,  # R_0 makes the majority's dwelling states its peaks
        problem: str = "auto",  # "full" | "partial" | "auto": full when everybody saw all
        milp: bool = False,
        solver: str = "auto",
        time_limit_s: float = 60.0,
        warm_start: bool = False,
        placement: Placement | None = None,
        formulation: Formulation | None = None,  # None: Formulation()
    ) -> None:
        self.gamma = gamma
        self.lam = lam
        self.beta = beta
        self.score = score
        self.threshold = threshold
        self.action_cost = action_cost
        self.unvisited = unvisited
        self.dwell_weight = dwell_weight
        self.problem = problem
        self.milp = milp
        self.solver = solver
        self.time_limit_s = time_limit_s
        self.warm_start = warm_start
        self.placement = placement
        self.formulation = Formulation() if formulation is None else formulation
        self._session: HighsSession | None = None
        self._benders: BendersSolver | None = None
        self._last_fit: bytes | None = None  # the key of the last optimal fit (_fit_key)
        self._last_solve: SolveInfo | None = None  # and its summary

    @classmethod
    def paper(cls, **params: Any) -> Self:
        """The paper's configuration (``PAPER``); ``params`` override single settings."""
        return cls(**{**PAPER, **params})

    def _check_params(self) -> None:
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma: must lie in (0, 1), got {self.gamma}")
        for name in ("lam", "time_limit_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value}")
        for name in ("beta", "dwell_weight"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {value}")
        _choice("score", self.score, ("distance", "regret", "chi2"))
        check_threshold(self.threshold)
        _choice("unvisited", self.unvisited, ("free", "mean", "all"))
        _choice("problem", self.problem, ("auto", "full", "partial"))
        _choice("solver", self.solver, FIT_SOLVERS)
        for name in ("action_cost", "milp", "warm_start"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f"{name}: must be True or False, got {getattr(self, name)!r}")
        if self.placement is not None and not callable(getattr(self.placement, "backend", None)):
            raise ValueError("placement: must be a solver.placement.Placement or None")
        if not isinstance(self.formulation, Formulation):
            raise ValueError(f"formulation: must be a Formulation, got {self.formulation!r}")
        self.formulation.check()

    def fit(
        self,
        P: FloatArray,
        policies: IntArray,
        visited: BoolArray | None = None,
        sample_weight: FloatArray | None = None,
        counts: FloatArray | IntArray | None = None,
        dwelling: FloatArray | None = None,
        disc: Discretization | None = None,
    ) -> JointIRLDetector:
        """Solve the joint program for N agents. P (m, n, n); policies (N, n) int, -1 where
        unvisited; visited (N, n) bool (default policies >= 0); sample_weight (N,) > 0;
        counts (N, n, m) >= 0, samples per agent, state and action (needed by
        score="regret"; their sums over the actions are the agents' occupancy); dwelling
        (n,) >= 0, where ordinary traffic spends its time, for the majority-dwelling term
        (``dwell_weight`` > 0; e.g. ``TransitionModel.dwelling`` of the training data,
        normalised here); default: ``majority_dwelling`` of the agents' occupancy, estimated
        from the agents themselves; disc, the states' and actions' cuts the counts were
        made on (needed by score="chi2", whose shares read them)."""
        self._check_params()
        t_in = time.perf_counter()
        data = self._inputs(P, policies, visited, sample_weight, counts, dwelling, disc)
        key = self._fit_key(data)
        if self.warm_start and key == self._last_fit:
            self.solve_: SolveInfo = self._cached_solve(time.perf_counter() - t_in)
            return self
        self._last_fit = None  # a fit that fails leaves no answer to stand for these inputs
        t0 = time.perf_counter()
        form = self._form(data)
        blocks = self._blocks(data)
        lp = self._program(data, form, blocks)
        values = self._solve(lp, data.pi.shape[0], assembly_s=time.perf_counter() - t0)
        self._extract(lp, values, blocks.block_of)
        self.scores_: FloatArray = self._score(data)
        self.problem_, self.distance_ = form, lp.options.distance
        self.threshold_ = self._threshold(self.scores_)
        self.labels_ = self.predict()
        self._majority_reward(data)
        if self.solve_.status == "optimal":
            self._last_fit, self._last_solve = key, self.solve_
        return self

    def _majority_reward(self, data: FitInputs) -> None:
        """The majority's soft reward (``solver.soft_policy``) from the pooled counts of the
        agents this fit does not flag, started from the program's R_0 and action costs, and
        every agent's reward as a departure from it: ``majority_reward_`` and
        ``agent_rewards_`` (None without counts)."""
        self.majority_reward_: SoftReward | None = None
        self.agent_rewards_: IndividualRewards | None = None
        if data.q is None:
            return
        ref = data.active & (self.labels_ == 0)
        if not ref.any():  # everybody flagged: the majority is every agent with visits
            ref = data.active
        pooled = data.q[ref].sum(axis=0)
        if pooled.sum() <= 0:
            return
        gamma = float(self.gamma)
        soft = fit_soft_reward(data.P, pooled, gamma, self.r0_, self.action_costs_)
        self.majority_reward_ = soft
        self.agent_rewards_ = individual_rewards(data.P, data.q, gamma, soft, AGENT_REWARD_LAM)

    def _fit_key(self, data: FitInputs) -> bytes:
        """A digest of everything a fit reads: the checked inputs and the settings."""
        h = hashlib.sha1()
        for a in (data.P, data.pi, data.w, data.q, data.dwelling):
            if a is None:
                h.update(b"-")
            else:
                h.update(repr((a.shape, a.dtype.str)).encode())
                h.update(np.ascontiguousarray(a).tobytes())
        settings = (
            self.gamma, self.lam, self.beta, self.score, self.threshold, self.action_cost,
            self.unvisited, self.dwell_weight, self.problem, self.milp, self.solver,
            self.time_limit_s, self.formulation, data.disc, id(self.placement),
        )  # fmt: skip
        h.update(repr(settings).encode())
        return h.digest()

    def _cached_solve(self, seconds: float) -> SolveInfo:
        """The summary of a fit whose inputs and settings were the last optimal fit's: its
        answer, nothing solved."""
        assert self._last_solve is not None
        return replace(
            self._last_solve,
            seconds=seconds,
            iterations=0,
            warm_start=True,
            assembly_seconds=0.0,
            rounds=0,
            master_seconds=0.0,
            subproblem_seconds=0.0,
            transfer_seconds=0.0,
            retried_batches=0,
            subproblem_cpu_seconds=0.0,
            master_cpu_seconds=0.0,
            cached=True,
        )

    def _inputs(
        self,
        P: FloatArray,
        policies: IntArray,
        visited: BoolArray | None,
        sample_weight: FloatArray | None,
        counts: FloatArray | IntArray | None,
        dwelling: FloatArray | None,
        disc: Discretization | None,
    ) -> FitInputs:
        """The checked inputs, with what this detector's settings need of them."""
        if self.score == "chi2" and (disc is None or counts is None):
            raise ValueError('disc and counts: required when score="chi2"')
        if counts is None and (
            self.score == "regret" or (self.dwell_weight > 0 and dwelling is None)
        ):
            raise ValueError(
                'counts: required when score="regret", or dwell_weight > 0 without dwelling'
            )
        return fit_inputs(P, policies, visited, sample_weight, counts, dwelling, disc)

    def _form(self, data: FitInputs) -> str:
        """The program's form: "full" (Problem 1) when asked or when every agent visited every
        state, else "partial" (P_relax)."""
        everywhere = bool(data.visited.all())
        if self.problem == "full" and not everywhere:
            raise ValueError("problem: 'full' needs every agent to visit every state")
        if self.problem == "auto":
            return "full" if everywhere else "partial"
        return self.problem

    def _blocks(self, data: FitInputs) -> Blocks:
        """The agents with visits as the program's blocks (merged when their policies agree)."""
        return agent_blocks(data, bool(self.formulation.merge_identical))

    def _null_action(self, data: FitInputs) -> int:
        """The action of cost 0: the formulation's, or the one the policies choose most often."""
        m = data.P.shape[0]
        null = self.formulation.null_action
        if null is None:
            null = int(np.bincount(data.pi[data.visited], minlength=m).argmax())
        if not 0 <= null < m:
            raise ValueError(f"formulation.null_action: must lie in [0, {m}), got {null}")
        return int(null)

    def _options(self, form: str, null_action: int) -> ProgramOptions:
        f = self.formulation
        floor = self.beta if f.beta_floor is None else f.beta_floor
        return ProgramOptions(
            gamma=float(self.gamma),
            lam=float(self.lam),
            beta=float(self.beta if f.beta_mode == "fixed" else floor),
            beta_mode=f.beta_mode,
            form=form,
            distance="l1" if form == "full" else "linf",
            milp=bool(self.milp),
            elastic=bool(f.elastic),
            slack_penalty=float(f.slack_penalty),
            drop_uninformative=bool(f.drop_uninformative),
            unvisited=self.unvisited,
            action_cost=bool(self.action_cost),
            null_action=null_action,
            dwell_weight=float(self.dwell_weight),
        )

    def _program(self, data: FitInputs, form: str, blocks: Blocks) -> LinearProgram:
        """The joint program on the blocks, with the majority's dwelling d when weighted."""
        options = self._options(form, self._null_action(data))
        d, occ = data.dwelling, data.occupancy
        if self.dwell_weight <= 0:
            d = None
        elif d is None:
            assert occ is not None  # checked by _inputs
            d = majority_dwelling(occ[data.active])
        self.dwelling_: FloatArray | None = d
        lp = build_program(data.P, blocks.pi, blocks.weights, options, d)
        if self.solver == "benders" and lp.is_mip:
            raise ValueError("solver: 'benders' solves the LP relaxation only (milp=False)")
        return lp

    def _solve(self, lp: LinearProgram, N: int, assembly_s: float) -> FloatArray:
        """The program's solution (its columns' values); ``solve_`` summarises the solve."""
        limit = float(self.time_limit_s)
        if use_benders(self.solver, lp):
            values, info = self._decomposition().solve(lp, time_limit_s=limit, agents=N)
        else:
            method = "auto" if self.solver == "benders" else self.solver
            values, info = self._highs().solve(lp, solver=method, time_limit_s=limit, agents=N)
        self.solve_ = replace(info, assembly_seconds=assembly_s)
        if values is None:
            raise SolveFailedError(
                f"HiGHS returned no usable solution ({info.status})", self.solve_
            )
        return values

    def _decomposition(self) -> BendersSolver:
        # warm: the cuts and bases of blocks whose data are unchanged carry over
        old = self._benders
        if old is None or not self.warm_start or old.placement is not self.placement:
            self._benders = BendersSolver(placement=self.placement)
        assert self._benders is not None
        return self._benders

    def _highs(self) -> HighsSession:
        if not self.warm_start:
            return HighsSession(warm=False)
        if self._session is None:
            self._session = HighsSession(warm=True)
        return self._session

    def _score(self, data: FitInputs) -> FloatArray:
        """The detection measure (N,) of ``score``: d(R_0, R_i), the regret under R_0 clipped
        at 0, or the robust chi-square of the agents' features."""
        scores = self.distances_.copy()
        if data.q is not None:
            reg = regret(data.P, self.r0_, float(self.gamma), data.q, self.action_costs_)
            self.regret_: FloatArray = np.where(data.active, reg / self.score_scale_, 0.0)
            if self.score == "regret":
                scores = np.maximum(self.regret_, 0.0)
        self.features_: OccupancyFeatures | None = None
        self.chi2_: RobustFit | None = None
        if self.score == "chi2":
            assert data.q is not None and data.disc is not None  # checked by _inputs
            scores = self._chi2(data.q, data.disc, data.active)
        return scores

    def _chi2(self, q: FloatArray, disc: Discretization, active: BoolArray) -> FloatArray:
        """The robust chi-square score (``solver.occupancy``) of every agent: the majority is
        estimated on the agents with visits; the others score 0."""
        feats = occupancy_features(q, disc)
        fit = robust_chi2(feats.Z[active], one_sided=SPREAD)
        d2 = np.zeros(q.shape[0])
        d2[active] = fit.d2
        self.features_, self.chi2_ = feats, fit
        return d2

    def _extract(self, lp: LinearProgram, values: FloatArray, block_of: IntArray) -> None:
        """The fitted attributes of the solution (``solver.extract``), agent by agent."""
        sol = extract(lp, values, block_of, bool(self.formulation.normalize))
        self.r0_, self.beta_, self.x_ = sol.r0, sol.beta, sol.x
        self.rewards_, self.extended_rewards_ = sol.rewards, sol.extended_rewards
        self.values_, self.slack_, self.action_costs_ = sol.values, sol.slack, sol.action_costs
        self.distances_, self.score_scale_ = sol.distances, sol.scale
        self.block_of_ = block_of

    def _threshold(self, scores: FloatArray) -> float:
        """The threshold of ``threshold``: eps, the contamination's, or the score's rule."""
        thr = self.threshold
        if isinstance(thr, Contamination):
            return threshold_contamination(scores, thr.share)
        if thr != "auto":
            return threshold_eps(scores, float(thr))
        if self.score == "regret":  # agents without visits carry no regret (fit needs one)
            return threshold_regret(self.regret_[self.block_of_ >= 0])
        if self.score == "chi2":
            assert self.chi2_ is not None
            return threshold_chi2(self.chi2_.d2, self.chi2_.dof)
        return threshold_auto(scores)

    @property
    def reported_r0_(self) -> FloatArray:
        """(n,) the R_0 that is reported: the majority's soft reward, or the program's R_0 when
        ``fit`` got no counts."""
        soft = self.majority_reward_
        return self.r0_ if soft is None else soft.r0

    @property
    def reported_rewards_(self) -> FloatArray:
        """(N, n) the R_i that are reported: each agent's departure from the majority's soft
        reward (``agent_rewards_``), or the program's R_i when ``fit`` got no counts."""
        ind = self.agent_rewards_
        return self.rewards_ if ind is None else ind.R

    @property
    def metric_(self) -> str:
        """What ``scores_`` measure, by the contract's name: "regret", "chi2", or the distance
        ("l1", "linf") with "_visited" in the partial form (e.g. "linf_visited")."""
        if self.score in ("regret", "chi2"):
            return self.score
        return f"{self.distance_}_visited" if self.problem_ == "partial" else str(self.distance_)

    def predict(self, eps: float | None = None) -> IntArray:
        """Labels (N,) int, 1 = anomalous: score > eps (default: the fitted ``threshold_``)."""
        if not hasattr(self, "scores_"):
            raise RuntimeError("predict: call fit first")
        thr = self.threshold_ if eps is None else threshold_eps(self.scores_, eps)
        labels: IntArray = (self.scores_ > thr).astype(np.int64)
        return labels
