"""Case study B evaluation: the variants of the method (as printed, then one change at a time)
and the work item that scores one pool with one variant or with the baselines.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.metrics import accuracy_f1
from detection.pipeline import PipelineConfig, TransitionModel, fit_model
from detection.tracks import AgentTrack
from experiments.baselines import CLUSTERING, NAIVE
from experiments.case_b.data import Selection
from experiments.case_b.report import Outcome, ScoreTrace

EPS = (0.05, 0.1, 0.15)


@dataclass(frozen=True)
class Variant:
    """One configuration of the pipeline and detector; ``eps`` lists fixed thresholds to report
    besides the automatic one (``auto=False``: only the fixed ones); ``reference=False`` drops
    the training data's dwelling from the model (``TransitionModel.dwelling``), so that the
    detector picks the majority's occupancy cluster from the pool alone."""

    name: str
    pipeline: PipelineConfig
    detector: dict[str, Any] = field(default_factory=dict)
    eps: tuple[float, ...] = ()
    auto: bool = True
    reference: bool = True


@dataclass(frozen=True)
class Task:
    """Score one pool: with ``variant`` (and its model), or with the baselines when None."""

    profile: str
    selection: Selection
    tracks: list[AgentTrack]  # the pool, in selection order
    variant: Variant | None
    model: TransitionModel | None
    seed: int


@dataclass(frozen=True)
class TaskResult:
    outcomes: list[Outcome]
    trace: ScoreTrace | None
    solve_status: str | None
    solve_seconds: float


def models_for(variants: list[Variant], train: list[AgentTrack]) -> dict[str, TransitionModel]:
    """The transition model of each variant from the training trajectories."""
    models = {}
    for v in variants:
        m = fit_model(train, v.pipeline)
        models[v.name] = m if v.reference else replace(m, dwelling=None)
    return models


def _outcome(t: Task, method: str, pred: NDArray[np.int64]) -> Outcome:
    acc, f1 = accuracy_f1(t.selection.y, pred)
    return Outcome(t.profile, method, t.selection.rate, t.selection.run, acc, f1)


def run_baselines(t: Task) -> TaskResult:
    sel = t.selection
    rng = np.random.default_rng([t.seed, int(round(sel.rate * 100)), sel.run, 7])
    out = [_outcome(t, name, f(sel.y.size, rng, sel.rate)) for name, f in NAIVE.items()]
    seed = int(rng.integers(2**31))
    out += [_outcome(t, name, f(t.tracks, seed)) for name, f in CLUSTERING.items()]
    return TaskResult(out, None, None, 0.0)


def run_variant(t: Task) -> TaskResult:
    """Fit the detector on the pool; agents it could not score count as normal (score NaN)."""
    from detection.result import detect_tracks
    from solver import SolveFailedError

    assert t.variant is not None and t.model is not None
    v = t.variant
    sel = t.selection
    try:
        det = detect_tracks(t.tracks, t.model, v.pipeline, dict(v.detector))
    except SolveFailedError as e:
        zeros = np.zeros(sel.y.size, dtype=np.int64)
        out = [_outcome(t, f"{v.name}, eps={e_:g}", zeros) for e_ in v.eps]
        if v.auto:
            out.append(_outcome(t, v.name, zeros))
        return TaskResult(out, None, e.solve.status, e.solve.seconds)
    pos = {a: k for k, a in enumerate(det.agent_ids)}
    where = np.array([pos.get(tr.agent_id, -1) for tr in t.tracks])
    scores = np.asarray(det.detector.scores_, dtype=np.float64)
    full = np.where(where >= 0, scores[np.maximum(where, 0)], np.nan)

    def labels(lab: NDArray[np.int64]) -> NDArray[np.int64]:
        return np.where(where >= 0, np.asarray(lab)[np.maximum(where, 0)], 0).astype(np.int64)

    out = [_outcome(t, f"{v.name}, eps={e_:g}", labels(det.detector.predict(e_))) for e_ in v.eps]
    trace = None
    if v.auto:
        out.append(_outcome(t, v.name, labels(det.detector.labels_)))
        trace = ScoreTrace(
            t.profile, sel.rate, sel.run, full, sel.y, float(det.detector.threshold_)
        )
    s = det.detector.solve_
    return TaskResult(out, trace, str(s.status), float(s.seconds))


def run_task(t: Task) -> TaskResult:
    """Entry point of a worker process."""
    return run_baselines(t) if t.variant is None else run_variant(t)


def with_detector(v: Variant, name: str, **kw: Any) -> Variant:
    return replace(v, name=name, detector={**v.detector, **kw})


def with_formulation(v: Variant, name: str, **kw: Any) -> Variant:
    return with_detector(v, name, formulation=replace(v.detector["formulation"], **kw))


def with_pipeline(v: Variant, name: str, **kw: Any) -> Variant:
    return replace(v, name=name, pipeline=replace(v.pipeline, **kw))
