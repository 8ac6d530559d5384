"""From per-agent tracks to the MDP data: transitions, counts D and Q, policies, the model file.

``PipelineConfig`` gathers every choice between raw samples and the solver's inputs: the
discretisation thresholds (``solver.discretize.Discretization``), an optional coarser sampling
period, the minimum number of transitions an agent needs to be scored, and the prior / smoothing
of the transition-model estimate.

Model file (``tas fit-model``): JSON ``{"format": "tas-transition-model", "version": 1,
"discretization": {...}, "sample_period_s": float | null, "prior": str, "alpha": float,
"n_agents": int, "n_transitions": int, "states": [...], "actions": [...], "counts": D}`` with
``D`` nested as ``D[s][a][s2]`` (shape (n, m, n)). ``P`` is re-estimated from ``D`` on load,
so the file holds data, not a derived matrix.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from detection.tracks import AgentTrack
from solver.discretize import Discretization, count_actions, count_transitions

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

MODEL_FORMAT = "tas-transition-model"
MODEL_VERSION = 1
PRIORS = ("uniform", "stay", "state-pooled")


@dataclass(frozen=True)
class PipelineConfig:
    """Choices from samples to the solver's inputs."""

    disc: Discretization = field(default_factory=Discretization)
    sample_period_s: float | None = None  # None: use every sample
    min_transitions: int = 1  # agents with fewer transitions are not scored
    min_state_samples: int = 1  # an agent's state counts as visited from this many samples on
    prior: str = "uniform"  # rows of unseen (s, a); see solver.estimate_transition_model
    alpha: float = 0.0  # additive smoothing of the counts
    # policy (eq. 3) from the first k samples of every stay in a state (None: every sample);
    # the transition model always uses every transition
    entry_window: int | None = None

    def __post_init__(self) -> None:
        if self.prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {self.prior!r}")
        if self.sample_period_s is not None and not self.sample_period_s > 0:
            raise ValueError("sample_period_s must be > 0")
        if self.min_transitions < 1:
            raise ValueError("min_transitions must be >= 1")
        if self.min_state_samples < 1:
            raise ValueError("min_state_samples must be >= 1")
        if self.alpha < 0:
            raise ValueError("alpha must be >= 0")
        if self.entry_window is not None and self.entry_window < 1:
            raise ValueError("entry_window must be None or >= 1")


def track_transitions(
    track: AgentTrack, cfg: PipelineConfig
) -> tuple[IntArray, IntArray, IntArray]:
    """Transitions (s, a, s2) of one agent, split at time holes; shapes (K,).

    With ``cfg.sample_period_s`` the holes are found on the original samples (steps longer than
    ``disc.max_step_s``) and each piece between holes is subsampled on its own, so a coarser
    period never reads as a hole.
    """
    disc = cfg.disc
    if not cfg.sample_period_s:
        return disc.transitions(
            track.t_s,
            track.speed_mps,
            track.accel_mps2,
            track.lane,
            track.leader_speed_mps,
            track.gap_m,
        )
    inner = replace(disc, max_step_s=float("inf"))
    parts = []
    for seg in track.segments(disc.max_step_s):
        tr = track.piece(seg).subsample(cfg.sample_period_s)
        cols = (tr.t_s, tr.speed_mps, tr.accel_mps2, tr.lane, tr.leader_speed_mps, tr.gap_m)
        parts.append(inner.transitions(*cols))
    if not parts:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    s, a, s2 = (np.concatenate(x) for x in zip(*parts, strict=True))
    return s, a, s2


def transition_counts(
    tracks: list[AgentTrack], cfg: PipelineConfig
) -> tuple[NDArray[np.int64], int]:
    """D[s, a, s2] over all tracks, shape (n, m, n), and the number of transitions."""
    n, m = cfg.disc.n_states, cfg.disc.n_actions
    D = np.zeros((n, m, n), dtype=np.int64)
    for tr in tracks:
        s, a, s2 = track_transitions(tr, cfg)
        D += count_transitions(s, a, s2, n, m)
    return D, int(D.sum())


@dataclass(frozen=True)
class AgentData:
    """Per-agent action counts of the scored agents (``scored_agents``). Q has shape (N, n, m),
    rare states dropped."""

    agent_ids: list[str]
    Q: NDArray[np.int64]
    n_transitions: IntArray  # (N,)
    skipped: list[str]  # agents the rule left out (scored_agents)
    rows: NDArray[np.intp]  # (N,) each scored agent's index among the agents given


def stay_position(s: IntArray, s2: IntArray) -> IntArray:
    """Per transition: how many transitions of the same stay in state s precede it (0 on entry).

    A stay ends when the state changes or at a time hole (s[k] != s2[k-1]). Shapes (K,).
    """
    s, s2 = np.asarray(s), np.asarray(s2)
    if s.size == 0:
        return np.zeros(0, dtype=np.int64)
    cont = np.zeros(s.size, dtype=bool)
    cont[1:] = (s[1:] == s[:-1]) & (s2[:-1] == s[1:])
    idx = np.arange(s.size)
    start = np.maximum.accumulate(np.where(cont, 0, idx))
    return (idx - start).astype(np.int64)


def agent_counts(tracks: list[AgentTrack], cfg: PipelineConfig) -> AgentData:
    """Q_s^(i)(a) of every agent of ``tracks`` that ``scored_agents`` keeps."""
    n, m = cfg.disc.n_states, cfg.disc.n_actions
    qs: list[NDArray[np.int64]] = []
    ks: list[int] = []
    for tr in tracks:
        s, a, s2 = track_transitions(tr, cfg)
        ks.append(int(s.size))
        if cfg.entry_window is not None:
            keep = stay_position(s, s2) < cfg.entry_window
            s, a = s[keep], a[keep]
        qs.append(count_actions(s, a, n, m))
    Q = np.stack(qs) if qs else np.zeros((0, n, m), dtype=np.int64)
    return scored_agents([tr.agent_id for tr in tracks], Q, np.asarray(ks, dtype=np.int64), cfg)


def scored_agents(
    agent_ids: Sequence[str], Q: NDArray[np.int64], n_transitions: IntArray, cfg: PipelineConfig
) -> AgentData:
    """The one rule of who is scored, offline and in the service: an agent with at least
    ``cfg.min_transitions`` transitions and a visited state, one seen at least
    ``cfg.min_state_samples`` times (its rarer states are dropped first: ``drop_rare_states``).
    An agent without a visited state has no policy to learn a reward from.

    Q (N, n, m): every agent's action counts; n_transitions (N,): its transitions (with
    ``cfg.entry_window`` Q counts fewer)."""
    Q = drop_rare_states(np.asarray(Q, dtype=np.int64), cfg.min_state_samples)
    k = np.asarray(n_transitions, dtype=np.int64)
    keep = (k >= cfg.min_transitions) & (Q.sum(axis=(1, 2)) > 0)
    rows = np.flatnonzero(keep)
    ids = [agent_ids[i] for i in rows.tolist()]
    skipped = [a for a, kept in zip(agent_ids, keep.tolist(), strict=True) if not kept]
    return AgentData(ids, Q[rows], k[rows], skipped, rows)


def rule_text(cfg: PipelineConfig) -> str:
    """``scored_agents``'s rule in words, for the messages of an empty selection."""
    return (
        f"at least {cfg.min_transitions} transition(s) and a state seen "
        f"{cfg.min_state_samples} time(s)"
    )


def drop_rare_states(Q: NDArray[np.int64], min_state_samples: int) -> NDArray[np.int64]:
    """Q (..., n, m) with the rows of states visited fewer than ``min_state_samples`` times
    zeroed: a policy read off one or two samples is chance, not behaviour."""
    if min_state_samples <= 1:
        return Q
    out = np.array(Q, copy=True)
    out[Q.sum(axis=-1) < min_state_samples] = 0
    return out


def policies_of(Q: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Eq. (3) per agent: policies (N, n) with -1 at unvisited states, visited (N, n)."""
    from solver import policy_from_counts

    pis, vis = [], []
    for q in Q:
        pi, v = policy_from_counts(q)
        pis.append(pi)
        vis.append(v)
    n = Q.shape[1]
    if not pis:
        return np.zeros((0, n), dtype=np.int64), np.zeros((0, n), dtype=bool)
    return np.stack(pis).astype(np.int64), np.stack(vis).astype(bool)


@dataclass(frozen=True)
class TransitionModel:
    """Training counts and how to turn them into P; ``D`` has shape (n, m, n).

    ``dwelling`` (n,), when known: where the training traffic's majority spends its time
    (share of samples per state, ``solver.detector.majority_dwelling`` of the training agents).
    Detection gives it to the majority-dwelling term as where ordinary traffic dwells, instead
    of estimating that from the agents under test (docs/case-b.md); None for models without it.
    """

    cfg: PipelineConfig
    D: NDArray[np.int64]
    n_agents: int
    dwelling: FloatArray | None = None

    @property
    def n_transitions(self) -> int:
        return int(self.D.sum())

    def P(self) -> FloatArray:
        """The estimated transition model, shape (m, n, n) with P[a, s, s2]."""
        from solver import estimate_transition_model
        from solver.mdp import Prior

        prior = cast(Prior, self.cfg.prior)  # validated in PipelineConfig
        return estimate_transition_model(self.D, prior=prior, alpha=self.cfg.alpha)


def fit_model(tracks: list[AgentTrack], cfg: PipelineConfig) -> TransitionModel:
    """Count the training transitions of all tracks; the majority's dwelling of the agents
    ``scored_agents`` keeps (None when it keeps none)."""
    from solver.detector import majority_dwelling

    D, _ = transition_counts(tracks, cfg)
    occ = agent_counts(tracks, cfg).Q.sum(axis=2).astype(np.float64)
    dwelling = majority_dwelling(occ) if occ.sum() > 0 else None
    return TransitionModel(cfg, D, len(tracks), dwelling)


def model_to_dict(model: TransitionModel) -> dict[str, Any]:
    """The JSON object of a model file."""
    cfg = model.cfg
    return {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "discretization": {k: v for k, v in asdict(cfg.disc).items() if not k.startswith("_")},
        "sample_period_s": cfg.sample_period_s,
        "prior": cfg.prior,
        "alpha": cfg.alpha,
        "n_agents": model.n_agents,
        "n_transitions": model.n_transitions,
        "states": cfg.disc.state_labels(),
        "actions": cfg.disc.action_labels(),
        "counts": model.D.tolist(),
        **({} if model.dwelling is None else {"dwelling": model.dwelling.tolist()}),
    }


def save_model(model: TransitionModel, path: str | Path) -> None:
    Path(path).write_text(json.dumps(model_to_dict(model)) + "\n", encoding="utf-8")


class ModelFileError(ValueError):
    """A model file is unreadable or inconsistent; the message names the file and the field."""


def model_from_dict(d: Any, name: str = "model") -> TransitionModel:
    """Validate and rebuild a model; raises ModelFileError naming the field."""

    def bad(fld: str, msg: str) -> ModelFileError:
        return ModelFileError(f"{name}: {fld}: {msg}")

    if not isinstance(d, dict) or d.get("format") != MODEL_FORMAT:
        raise bad("format", f"not a {MODEL_FORMAT} file")
    if d.get("version") != MODEL_VERSION:
        raise bad("version", f"unsupported version {d.get('version')!r} (expected {MODEL_VERSION})")
    try:
        kw: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in d["discretization"].items()
        }
        disc = Discretization(**kw)
    except (KeyError, TypeError, ValueError) as e:
        raise bad("discretization", str(e)) from None
    try:
        cfg = PipelineConfig(
            disc,
            d.get("sample_period_s"),
            prior=d.get("prior", "uniform"),
            alpha=float(d.get("alpha", 0.0)),
        )
    except (TypeError, ValueError) as e:
        raise bad("prior", str(e)) from None
    try:
        D = np.asarray(d["counts"], dtype=np.int64)
    except (KeyError, TypeError, ValueError) as e:
        raise bad("counts", f"must be an integer array ({e})") from None
    shape = (disc.n_states, disc.n_actions, disc.n_states)
    if D.shape != shape:
        raise bad("counts", f"shape {D.shape} does not match the discretisation {shape}")
    if np.any(D < 0):
        raise bad("counts", "must be >= 0")
    dwelling = None
    if d.get("dwelling") is not None:  # optional: models written before it existed lack it
        try:
            dwelling = np.asarray(d["dwelling"], dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise bad("dwelling", f"must be an array of numbers ({e})") from None
        if dwelling.shape != (disc.n_states,):
            raise bad("dwelling", f"shape {dwelling.shape}, expected ({disc.n_states},)")
        if not np.all(np.isfinite(dwelling)) or np.any(dwelling < 0) or dwelling.sum() <= 0:
            raise bad("dwelling", "must be finite shares >= 0 with a positive sum")
    return TransitionModel(cfg, D, int(d.get("n_agents", 0)), dwelling)


def load_model(path: str | Path) -> TransitionModel:
    """Read a model file written by ``save_model``."""
    name = str(path)
    try:
        d = json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ModelFileError(f"{name}: json: invalid JSON ({e.msg}, line {e.lineno})") from None
    return model_from_dict(d, name)
