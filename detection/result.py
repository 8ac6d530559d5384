"""Detection on tracks, and the contract's result object of `tas detect --json`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from detection.fitting import Detection, detector_kwargs, fit_counts
from detection.pipeline import PipelineConfig, TransitionModel, agent_counts, rule_text
from detection.tracks import AgentTrack


def detect_tracks(
    tracks: list[AgentTrack],
    model: TransitionModel,
    cfg: PipelineConfig,
    params: Mapping[str, Any] | None = None,
) -> Detection:
    """Score every agent of ``tracks`` that ``cfg``'s rule selects against ``model``
    (``detection.fitting``, the service's path too); raises ValueError when none qualifies.

    ``params`` are keyword arguments of ``solver.JointIRLDetector`` (none: the project's
    default detector; ``{**solver.PAPER, ...}`` the paper's configuration).
    """
    from solver import JointIRLDetector

    data = agent_counts(tracks, cfg)
    if not data.agent_ids:
        raise ValueError(f"no agent has {rule_text(cfg)}; nothing to score")
    det = JointIRLDetector(**detector_kwargs(params))
    return fit_counts(data, model.P(), det, cfg.disc, dwelling=model.dwelling)


def _f(x: Any) -> float:
    return float(np.round(float(x), 12))


def agent_object(
    det: Detection,
    i: int,
    threshold: float | None = None,
    explanation: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The contract's agent object of agent ``i``, with ``explanation`` when given."""
    d = det.detector
    thr = d.threshold_ if threshold is None else threshold
    idx = np.flatnonzero(det.visited[i])
    labels = det.state_labels
    return {
        "agent_id": det.agent_ids[i],
        "distance": _f(d.scores_[i]),
        "flagged": bool(d.scores_[i] > thr),
        "visited_states": [labels[s] for s in idx],
        "reward": {labels[s]: _f(d.reported_rewards_[i, s]) for s in idx},
        "transitions": int(det.n_transitions[i]),
        **({} if explanation is None else {"explanation": explanation}),
    }


def result_object(det: Detection) -> dict[str, Any]:
    """The JSON object `tas detect --json` prints; every agent carries its explanation."""
    d = det.detector
    why = det.explanations()
    return {
        "threshold": _f(d.threshold_),
        "metric": det.metric,
        "states": list(det.state_labels),
        "r0": [_f(x) for x in d.reported_r0_],
        "agents": [agent_object(det, i, explanation=why[i]) for i in range(len(det.agent_ids))],
        "skipped_agents": list(det.skipped),
        "solve": d.solve_.to_dict(),
    }


def human_table(det: Detection) -> str:
    """A plain-text summary: agents by decreasing distance, flagged ones marked, then why each
    flagged agent is flagged (its explanation's summary)."""
    d = det.detector
    order = np.argsort(-np.asarray(d.scores_), kind="stable")
    width = max(8, *(len(a) for a in det.agent_ids))
    lines = [f"{'agent_id':<{width}}  {'distance':>9}  {'visited':>7}  flagged"]
    for i in order:
        flag = "ANOMALOUS" if d.scores_[i] > d.threshold_ else ""
        lines.append(
            f"{det.agent_ids[i]:<{width}}  {float(d.scores_[i]):9.4f}  "
            f"{int(det.visited[i].sum()):7d}  {flag}"
        )
    n_flag = int(np.sum(np.asarray(d.scores_) > d.threshold_))
    s = d.solve_
    lines.append(
        f"{n_flag} of {len(det.agent_ids)} agents flagged (threshold {d.threshold_:.4g}, "
        f"metric {det.metric}); solve {s.status} in {s.seconds:.2f} s"
        + (f"; {len(det.skipped)} agents skipped (too few transitions)" if det.skipped else "")
    )
    flagged = [i for i in order if d.scores_[i] > d.threshold_]
    if flagged:
        why = det.explanations()
        lines.append("why (the numbers behind each: --json):")
        lines += [f"  {det.agent_ids[i]}: {why[i]['summary']}" for i in flagged]
    return "\n".join(lines)


def label_scores(det: Detection, labels: dict[str, bool]) -> dict[str, Any]:
    """Flags against ground truth (agent id -> anomalous), over the scored agents that have a
    label: counts, precision, recall and F1 (None where a ratio has no denominator), and the
    ROC AUC of the scores (None unless both kinds are labelled)."""
    from detection.metrics import roc_auc

    d = det.detector
    flagged = np.asarray(d.scores_) > d.threshold_
    have = [k for k, a in enumerate(det.agent_ids) if a in labels]
    y = np.array([labels[det.agent_ids[k]] for k in have], dtype=np.int64)
    both = 0 < int(y.sum()) < y.size
    auc = roc_auc(y, np.asarray(d.scores_)[have]) if both else None
    pairs = [
        (labels[a], bool(f)) for a, f in zip(det.agent_ids, flagged, strict=True) if a in labels
    ]
    tp = sum(1 for y, f in pairs if y and f)
    fp = sum(1 for y, f in pairs if not y and f)
    fn = sum(1 for y, f in pairs if y and not f)
    precision = tp / (tp + fp) if tp + fp else None
    recall = tp / (tp + fn) if tp + fn else None
    f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else None
    return {
        "labelled": len(pairs),
        "anomalous": tp + fn,
        "true_positives": tp,
        "false_positives": fp,
        "false_negatives": fn,
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "auc": None if auc is None else float(auc),
    }


def label_line(scores: dict[str, Any]) -> str:
    """``label_scores`` in one line of text."""

    def r(x: float | None) -> str:
        return "-" if x is None else f"{x:.3f}"

    return (
        f"against {scores['labelled']} labelled agents ({scores['anomalous']} anomalous): "
        f"precision {r(scores['precision'])}, recall {r(scores['recall'])}, F1 {r(scores['f1'])}, "
        f"ROC AUC {r(scores.get('auc'))}"
    )
