"""JointIRLDetector: learn R_0 and every agent's R_i jointly, flag agents far from R_0.

Estimator shape (scikit-learn / PyOD): ``__init__`` stores hyperparameters; ``fit`` solves the
joint program of ``solver.program`` and sets ``r0_``, ``rewards_``, ``scores_``, ``threshold_``,
``labels_``, ``slack_``, ``solve_``; ``predict`` re-thresholds the stored scores.

The formulation as printed fails on real data in four ways; each is handled here:

1. Trivial reward with a variable margin. With beta a decision variable (beta >= 0) the
   optimum can be beta = 0 with every R_i = R_0 constant: a constant reward makes every policy
   optimal, costs nothing in the distance term, and flags nobody. Handling: in
   ``beta_mode="variable"`` beta_s has the floor ``beta_floor`` (default: ``beta``) > 0, so
   every reward must make its policy optimal by a positive margin, which a constant reward
   cannot (``beta_floor=0`` restores the printed problem).
2. One unexplainable agent makes everything infeasible. With a fixed beta > 0, an agent whose
   empirical policy no bounded reward makes strictly optimal (the paper's Example III.1, or
   noisy counts) has no feasible R_i, and the joint program, hence everybody's answer, is
   infeasible. Handling (``elastic=True``): each agent's margin rows get a slack_i >= 0,
   measured in units of beta, that costs ``slack_penalty`` (default 100) times the cost lam/N
   of flagging the agent per margin's worth; slack is thus dearer than flagging in the LP and
   in the MILP, and is used only where no reward meets the margin. ``slack_`` reports it in
   the units of the margin rows (beta * slack, so slack_i = beta: no margin at all):
   slack_i > 0 means no
   reward in the bounds explains agent i's behaviour by the margin beta.
3. Uninformative rows. Where another action has the same transition row as the policy's
   action, the margin row reads 0 >= beta_s: with a fixed beta it is infeasible (or forces
   slack on every agent visiting s), with a variable beta it forces beta_s = 0. Handling
   (``drop_uninformative=True``): such rows are removed (``solve_.dropped_rows`` counts them);
   an equal transition row gives no evidence either way.
4. Scale of the distances. d(R_0, R_i) grows with beta (a larger margin needs a larger
   reward range) and shrinks with lam, and rewards are defined only up to a positive affine
   map, so a fixed eps means different things on different data. Handling (``normalize``):
   ``scores_`` are divided by the range of R_0 on the states anyone visited
   (max - min of R_0 over the union of visited states), and the L1 distance is averaged over
   the compared states: score_i = ||H_i (R_0 - R_i)||_1 / (h_i * range) for "l1" and
   ||H_i (R_0 - R_i)||_inf / range for "linf". Both are invariant to R -> a R + b (a > 0)
   applied to all rewards and lie in [0, 1] when R_i stays within R_0's range.
   ``normalize=False`` gives the paper's raw ||.||_1 or ||.||_inf.

Beyond the paper (``unvisited="mean"``, the default; ``"free"`` gives the printed P_relax):
in the partial form V_k is free off the visited states, so an agent can justify any action by
claiming its alternatives lead to worthless unvisited states, and anomalies hide behind R_0.
Rows V_k(s) >= R_0(s) + gamma (P^a V_k)(s) off S_k (the Bellman inequality that the optimal
value of the paper's R_k = R_0 there satisfies; "mean": once with the actions' average row,
"all": for every action) close that door; see ``solver.program.unvisited_rows`` and
docs/solver.md for the measured effect.

Beyond the paper, two options for data whose drivers "keep" nearly everywhere (case study B):

- ``action_cost=True``: shared action costs c_a >= 0 (c of ``null_action`` = 0) in the
  reward, R(s) - c_a; without them a policy that keeps speed and lane in every visited state
  is explained by no state reward, so every agent needs margin slack (measured: 50 of 50 in
  a SUMO pool) and the rewards say nothing. See ``solver.program``.
- ``score="regret"``: the detection measure is the regret under R_0 (``solver.mdp.regret``),
  the reward per step that agent i forgoes, by the majority's reward, by where it spends its
  time (the dwelling regret) and by what it does there (the action regret), divided by R_0's
  range; it needs ``fit(..., counts=...)`` (samples per agent, state and action). Where two
  kinds of drivers take the same argmax actions in the states they share but settle in
  different states, or take the same actions at other rates (the distance cannot see either:
  both are explained by the same reward), the regret does. The automatic threshold is then
  ``solver.thresholds.threshold_regret``. ``distances_`` keeps d(R_0, R_i) and ``regret_``
  the signed regret (whenever counts are given).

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

import time
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from solver.decompose import BendersSolver
from solver.discretize import Discretization
from solver.highs import SOLVERS, HighsSession
from solver.mdp import check_transition_model, regret
from solver.occupancy import OccupancyFeatures, RobustFit, occupancy_features, robust_chi2
from solver.placement import Placement
from solver.program import LinearProgram, ProgramOptions, build_program
from solver.result import SolveFailedError, SolveInfo
from solver.thresholds import (
    threshold_auto,
    threshold_chi2,
    threshold_contamination,
    threshold_eps,
    threshold_regret,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

DEFAULT_BETA = 0.001  # see docs/solver.md: larger margins leave common case-A policies unexplained
DEFAULT_SLACK_PENALTY = 100.0
FIT_SOLVERS: tuple[str, ...] = (*SOLVERS, "benders")
# solver="auto" decomposes (solver.decompose) an LP with at least this many blocks; below it
# the one-piece interior point is as fast (docs/solver.md, "Decomposition")
BENDERS_MIN_BLOCKS = 100


def use_benders(solver: str, lp: LinearProgram) -> bool:
    """The one rule for the decomposition: asked for, or "auto" on an LP (not the MILP) with
    at least ``BENDERS_MIN_BLOCKS`` blocks."""
    if lp.is_mip:
        return False
    return solver == "benders" or (solver == "auto" and lp.layout.K >= BENDERS_MIN_BLOCKS)


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name}: must be one of {allowed}, got {value!r}")


def validate_inputs(
    P: FloatArray,
    policies: IntArray,
    visited: BoolArray | None,
    sample_weight: FloatArray | None,
) -> tuple[FloatArray, IntArray, FloatArray]:
    """Checked (P (m, n, n), policies (N, n) with -1 off the visited states, weights (N,))."""
    P = np.asarray(P, dtype=np.float64)
    check_transition_model(P)
    m, n, _ = P.shape
    pi = np.asarray(policies)
    if pi.ndim != 2 or pi.shape[1] != n:
        raise ValueError(f"policies: expected shape (N, {n}), got {pi.shape}")
    if pi.shape[0] == 0:
        raise ValueError("policies: no agents")
    if not np.issubdtype(pi.dtype, np.integer):
        raise ValueError(f"policies: expected integer actions, got dtype {pi.dtype}")
    pi = pi.astype(np.int64)
    if np.any((pi < -1) | (pi >= m)):
        i, s = np.argwhere((pi < -1) | (pi >= m))[0]
        raise ValueError(f"policies: agent {i} state {s} has action {pi[i, s]} outside [-1, {m})")
    vis = pi >= 0 if visited is None else np.asarray(visited, dtype=bool)
    if vis.shape != pi.shape:
        raise ValueError(f"visited: expected shape {pi.shape}, got {vis.shape}")
    if np.any(vis & (pi < 0)):
        i, s = np.argwhere(vis & (pi < 0))[0]
        raise ValueError(f"policies: agent {i} visited state {s} but has no action there (-1)")
    pi = np.where(vis, pi, -1)
    w = np.ones(pi.shape[0]) if sample_weight is None else np.asarray(sample_weight, float)
    if w.shape != (pi.shape[0],) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValueError(f"sample_weight: expected {pi.shape[0]} finite values > 0")
    return P, pi, w


def extend_rewards(lp: LinearProgram, V: FloatArray, costs: FloatArray | None = None) -> FloatArray:
    """Full rewards (K, n) under which each block's pi_k is optimal on its visited states.

    The partial form constrains R_k only on S_k. Off S_k take the greedy action
    mu(s) = argmax_a (P^a V_k)(s) and R~_k = V_k - gamma P^mu~ V_k with mu~ = pi_k on S_k:
    then V_k is the value of mu~ under R~_k, and mu~ satisfies the optimality conditions
    everywhere (the margin rows on S_k, greediness off it), so policy iteration on R~_k
    returns pi_k on S_k when the margin is positive and the slack zero. Equal to R_k on S_k.
    With action costs (m,), R~_k = V_k - gamma P^mu~ V_k + c_mu~ and mu maximises
    gamma P^a V_k - c_a.
    """
    P, gamma = lp.P, lp.options.gamma
    c = np.zeros(P.shape[0]) if costs is None else costs
    q = np.einsum("asn,kn->ksa", P, V) - c[None, None, :] / gamma  # (K, n, m), Q - R(s)
    pi = np.where(lp.policies >= 0, lp.policies, np.argmax(q, axis=2))
    M = P[pi, np.arange(lp.layout.n)[None, :], :]  # (K, n, n)
    ext: FloatArray = V - gamma * np.einsum("ksn,kn->ks", M, V) + c[pi]
    return ext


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
    ``scores_`` (N,) the detection measure (``score``: the normalised distances, or the
    regret clipped at 0), ``score_scale_`` their divisor; ``distances_`` (N,) the
    normalised distances; ``regret_`` (N,) the signed regret (only when ``fit`` got
    counts); ``action_costs_`` (m,) the shared action costs (zeros without
    ``action_cost``);
    ``threshold_``; ``labels_`` (N,) 1 = anomalous; ``slack_`` (N,) elastic margin slack;
    ``solve_`` SolveInfo; ``problem_`` and ``distance_`` as resolved from "auto";
    ``metric_`` the contract's name of what ``scores_`` measure;
    ``block_of_`` (N,) each agent's block in the program (-1: no visits); ``dwelling_`` (n,)
    the majority's dwelling the term used (given to ``fit`` or estimated), None without it.
    """

    def __init__(
        self,
        *,
        gamma: float = 0.9,
        lam: float = 10.0,
        beta: float = DEFAULT_BETA,
        beta_mode: str = "fixed",
        beta_floor: float | None = None,
        problem: str = "auto",
        distance: str = "auto",
        threshold: str = "auto",
        eps: float | None = None,
        contamination: float | None = None,
        milp: bool = False,
        time_limit_s: float = 60.0,
        slack_penalty: float = DEFAULT_SLACK_PENALTY,
        elastic: bool = True,
        drop_uninformative: bool = True,
        normalize: bool = True,
        merge_identical: bool = True,
        warm_start: bool = False,
        solver: str = "auto",
        unvisited: str = "mean",
        action_cost: bool = False,
        null_action: int | None = None,
        score: str = "distance",
        cost_max: float = 10.0,
        dwell_weight: float = 0.0,
        placement: Placement | None = None,
    ) -> None:
        self.gamma = gamma
        self.lam = lam
        self.beta = beta
        self.beta_mode = beta_mode
        self.beta_floor = beta_floor
        self.problem = problem
        self.distance = distance
        self.threshold = threshold
        self.eps = eps
        self.contamination = contamination
        self.milp = milp
        self.time_limit_s = time_limit_s
        self.slack_penalty = slack_penalty
        self.elastic = elastic
        self.drop_uninformative = drop_uninformative
        self.normalize = normalize
        self.merge_identical = merge_identical
        self.warm_start = warm_start
        self.solver = solver
        self.unvisited = unvisited
        self.action_cost = action_cost
        self.null_action = null_action
        self.score = score
        self.cost_max = cost_max
        self.dwell_weight = dwell_weight
        self.placement = placement
        self._session: HighsSession | None = None
        self._benders: BendersSolver | None = None

    def _check_params(self) -> None:
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma: must lie in (0, 1), got {self.gamma}")
        for name in ("lam", "time_limit_s", "slack_penalty"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value}")
        for name in ("beta", "dwell_weight"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {value}")
        if self.beta_floor is not None and not (
            np.isfinite(self.beta_floor) and self.beta_floor >= 0
        ):
            raise ValueError(f"beta_floor: must be a finite number >= 0, got {self.beta_floor}")
        _choice("beta_mode", self.beta_mode, ("fixed", "variable"))
        _choice("problem", self.problem, ("auto", "full", "partial"))
        _choice("distance", self.distance, ("auto", "l1", "linf"))
        _choice("threshold", self.threshold, ("auto", "eps", "contamination"))
        _choice("solver", self.solver, FIT_SOLVERS)
        _choice("unvisited", self.unvisited, ("free", "mean", "all"))
        _choice("score", self.score, ("distance", "regret", "chi2"))
        if self.threshold == "eps" and self.eps is None:
            raise ValueError("eps: required when threshold='eps'")
        if self.threshold == "contamination" and self.contamination is None:
            raise ValueError("contamination: required when threshold='contamination'")

    def _options(self, form: str, distance: str, null_action: int) -> ProgramOptions:
        floor = self.beta if self.beta_floor is None else self.beta_floor
        return ProgramOptions(
            gamma=float(self.gamma),
            lam=float(self.lam),
            beta=float(self.beta if self.beta_mode == "fixed" else floor),
            beta_mode=self.beta_mode,
            form=form,
            distance=distance,
            milp=bool(self.milp),
            elastic=bool(self.elastic),
            slack_penalty=float(self.slack_penalty),
            drop_uninformative=bool(self.drop_uninformative),
            unvisited=self.unvisited,
            action_cost=bool(self.action_cost),
            null_action=null_action,
            cost_max=float(self.cost_max),
            dwell_weight=float(self.dwell_weight),
        )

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
        if self.score == "chi2" and (disc is None or counts is None):
            raise ValueError('disc and counts: required when score="chi2"')
        P, pi, w = validate_inputs(P, policies, visited, sample_weight)
        N, n = pi.shape
        q = occ = None
        if counts is not None:
            q = np.asarray(counts, dtype=np.float64)
            shape = (N, n, P.shape[0])
            if q.shape != shape or not np.all(np.isfinite(q)) or np.any(q < 0):
                raise ValueError(f"counts: expected shape {shape} with finite values >= 0")
            occ = q.sum(axis=2)
        elif self.score == "regret" or (self.dwell_weight > 0 and dwelling is None):
            raise ValueError(
                'counts: required when score="regret", or dwell_weight > 0 without dwelling'
            )
        if disc is not None and (disc.n_states, disc.n_actions) != (n, P.shape[0]):
            raise ValueError(f"disc: has {disc.n_states} states and {disc.n_actions} actions, "
                             f"the model {n} and {P.shape[0]}")  # fmt: skip
        ref = None
        if dwelling is not None:
            ref = np.asarray(dwelling, dtype=np.float64)
            ok = ref.shape == (n,) and bool(np.all(np.isfinite(ref)) and np.all(ref >= 0))
            if not ok or ref.sum() <= 0:
                raise ValueError(f"dwelling: expected {n} finite shares >= 0 with a positive sum")
            ref = ref / ref.sum()
        vis = pi >= 0
        active = vis.any(axis=1)
        if not active.any():
            raise ValueError("policies: no agent visited any state")
        form = self.problem
        if form == "auto":
            form = "full" if vis.all() else "partial"
        if form == "full" and not vis.all():
            raise ValueError("problem: 'full' needs every agent to visit every state")
        distance = self.distance
        if distance == "auto":
            distance = "l1" if form == "full" else "linf"
        t0 = time.perf_counter()
        act = np.flatnonzero(active)
        if self.merge_identical:
            blocks, inverse = np.unique(pi[act], axis=0, return_inverse=True)
            inverse = inverse.reshape(-1)
            weights = np.bincount(inverse, weights=w[act]).astype(np.float64)
        else:
            blocks, inverse, weights = pi[act], np.arange(act.size), w[act]
        null = self.null_action
        if null is None:  # the action the agents' policies choose most often
            null = int(np.bincount(pi[vis], minlength=P.shape[0]).argmax())
        if not 0 <= null < P.shape[0]:
            raise ValueError(f"null_action: must lie in [0, {P.shape[0]}), got {null}")
        target = None
        if self.dwell_weight > 0:
            if ref is not None:
                target = ref
            else:
                assert occ is not None  # checked above
                target = majority_dwelling(occ[act])
        self.dwelling_: FloatArray | None = target
        lp = build_program(P, blocks, weights, self._options(form, distance, null), target)
        assembly = time.perf_counter() - t0
        if self.solver == "benders" and lp.is_mip:
            raise ValueError("solver: 'benders' solves the LP relaxation only (milp=False)")
        if use_benders(self.solver, lp):
            # warm: the cuts and bases of blocks whose data are unchanged carry over
            if (
                self._benders is None
                or not self.warm_start
                or self._benders.placement is not self.placement
            ):
                self._benders = BendersSolver(placement=self.placement)
            values, info = self._benders.solve(lp, time_limit_s=float(self.time_limit_s), agents=N)
        else:
            if self.warm_start:
                if self._session is None:
                    self._session = HighsSession(warm=True)
                session = self._session
            else:
                session = HighsSession(warm=False)
            values, info = session.solve(
                lp,
                solver="auto" if self.solver == "benders" else self.solver,
                time_limit_s=float(self.time_limit_s),
                agents=N,
            )
        info = replace(info, assembly_seconds=assembly)
        self.solve_: SolveInfo = info
        if values is None:
            raise SolveFailedError(f"HiGHS returned no usable solution ({info.status})", info)
        block_of = np.full(N, -1, dtype=np.int64)
        block_of[act] = inverse
        self._extract(lp, values, block_of)
        scores = self.distances_.copy()
        if q is not None:
            reg = regret(P, self.r0_, float(self.gamma), q, self.action_costs_)
            self.regret_: FloatArray = np.where(active, reg / self.score_scale_, 0.0)
            if self.score == "regret":
                scores = np.maximum(self.regret_, 0.0)
        self.features_: OccupancyFeatures | None = None
        self.chi2_: RobustFit | None = None
        if self.score == "chi2":
            assert q is not None and disc is not None  # checked above
            scores = self._chi2(q, disc, np.asarray(active, dtype=bool))
        self.scores_: FloatArray = scores
        self.problem_, self.distance_ = form, distance
        self.threshold_ = self._threshold(self.scores_)
        self.labels_ = self.predict()
        return self

    def _chi2(self, q: FloatArray, disc: Discretization, active: BoolArray) -> FloatArray:
        """The robust chi-square score (``solver.occupancy``) of every agent: the majority is
        estimated on the agents with visits; the others score 0."""
        feats = occupancy_features(q, disc)
        fit = robust_chi2(feats.X[active], feats.samples[active])
        d2 = np.zeros(q.shape[0])
        d2[active] = fit.d2
        self.features_, self.chi2_ = feats, fit
        return d2

    def _extract(self, lp: LinearProgram, values: FloatArray, block_of: IntArray) -> None:
        lay = lp.layout
        ent = lay.entries
        r0 = values[lay.slice("R0")].copy()
        Rb = np.broadcast_to(r0, (lay.K, lay.n)).copy()  # (K, n), R_0 off the visited states
        Rb[ent.block, ent.state] = values[lay.slice("R")]
        diff = np.zeros((lay.K, lay.n))
        diff[ent.block, ent.state] = np.abs(Rb[ent.block, ent.state] - r0[ent.state])
        union = np.zeros(lay.n, dtype=bool)
        union[ent.state] = True
        scale = float(np.ptp(r0[union])) if self.normalize else 1.0
        self.score_scale_ = scale if scale > 1e-12 else 1.0
        if lp.options.distance == "l1":
            raw = diff.sum(axis=1) / (ent.counts if self.normalize else 1.0)
        else:
            raw = diff.max(axis=1)
        block_scores = raw / self.score_scale_
        active = block_of >= 0
        b = np.where(active, block_of, 0)
        self.r0_ = r0
        self.beta_ = values[lay.slice("beta")].copy()
        self.rewards_ = np.where(active[:, None], Rb[b], r0[None, :])
        self.distances_: FloatArray = np.where(active, block_scores[b], 0.0)
        slack_abs = lp.options.beta * np.maximum(values[lay.slice("slack")], 0.0)  # margin units
        self.slack_ = np.where(active, slack_abs[b], 0.0)
        self.x_ = np.where(active, values[lay.slice("x")][b], 0.0)
        V = values[lay.slice("V")].reshape(lay.K, lay.n)
        self.values_ = np.where(active[:, None], V[b], np.nan)
        m = lp.P.shape[0]
        self.action_costs_: FloatArray = (
            values[lay.slice("c")].copy() if lay.n_costs else np.zeros(m)
        )
        ext = extend_rewards(lp, V, self.action_costs_)
        self.extended_rewards_ = np.where(active[:, None], ext[b], r0[None, :])
        self.block_of_ = block_of

    def _threshold(self, scores: FloatArray) -> float:
        if self.threshold == "eps" or (self.threshold == "auto" and self.eps is not None):
            return threshold_eps(scores, float(self.eps))  # type: ignore[arg-type]
        if self.threshold == "contamination" or self.contamination is not None:
            return threshold_contamination(scores, float(self.contamination))  # type: ignore[arg-type]
        if self.score == "regret":  # agents without visits carry no regret (fit needs one)
            return threshold_regret(self.regret_[self.block_of_ >= 0])
        if self.score == "chi2":
            assert self.chi2_ is not None
            return threshold_chi2(self.chi2_.d2, self.chi2_.dof)
        return threshold_auto(scores)

    @property
    def metric_(self) -> str:
        """What ``scores_`` measure, by the contract's name: "regret", or the distance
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
