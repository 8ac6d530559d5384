"""``detect(observations)``: offline detection in one call, the same as ``tas detect``.

The observations (a path in any format ``tas detect`` reads, a pandas DataFrame, or an iterable
of observation objects) become tracks; the transition model is estimated from them (or read from
a ``tas fit-model`` file), and the project's default detector (``solver.JointIRLDetector()``:
the robust chi-square score, the automatic threshold) scores every driver, as ``tas detect``
does: the same configuration functions (``detection.defaults``), the same flags.

There is no estimator with ``fit`` and ``predict`` here: R_0 and every driver's reward come from
one joint program over all drivers, so a driver outside it has no score to predict. The fitted
detector itself is ``DetectionResult.detection.detector`` (``solver.JointIRLDetector``'s
``scores_``, ``threshold_``, ``reported_r0_``, ``reported_rewards_``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from detection.defaults import detector_choices, pipeline_for, with_default_filters
from detection.fitting import Detection
from detection.pipeline import TransitionModel, fit_model, load_model
from detection.result import detect_tracks, human_table, label_line, label_scores, result_object
from observations.formats import ImportOptions
from traffic_anomaly.inputs import Source, read_input

if TYPE_CHECKING:
    import pandas as pd


@dataclass(frozen=True)
class DetectionResult:
    """The answer of ``detect``: the contract's result object (``to_dict``), the scores and
    flags as a table (``to_frame``), each driver's explanation, and R_0.

    ``detection`` is the fitted detector with its agents (``detection.fitting.Detection``);
    ``labels`` the ground truth given (or a recording's own), ``None`` without."""

    detection: Detection
    labels: Mapping[str, bool] | None = None

    @property
    def agent_ids(self) -> list[str]:
        """The scored drivers, in order of first appearance."""
        return list(self.detection.agent_ids)

    @property
    def scores(self) -> NDArray[np.float64]:
        """Every scored driver's score (the measure ``metric`` names), shape (N,)."""
        return np.asarray(self.detection.detector.scores_, dtype=np.float64)

    @property
    def threshold(self) -> float:
        """A driver is flagged when its score exceeds this."""
        return float(self.detection.detector.threshold_)

    @property
    def metric(self) -> str:
        return self.detection.metric

    @property
    def flagged(self) -> list[str]:
        """The flagged drivers, largest score first."""
        s = self.scores
        order = np.argsort(-s, kind="stable")
        return [self.detection.agent_ids[i] for i in order if s[i] > self.threshold]

    @property
    def skipped(self) -> list[str]:
        """Drivers left out by the selection rule (too few transitions or samples)."""
        return list(self.detection.skipped)

    @property
    def states(self) -> list[str]:
        """The state labels (``solver.discretize``'s format)."""
        return list(self.detection.state_labels)

    @property
    def r0(self) -> dict[str, float]:
        """R_0, the majority's reward, by state label: the reward ``tas detect`` reports
        (``solver.JointIRLDetector.reported_r0_``)."""
        r0 = np.asarray(self.detection.detector.reported_r0_, dtype=np.float64)
        return dict(zip(self.states, r0.tolist(), strict=True))

    @property
    def solve(self) -> dict[str, Any]:
        """The solve summary: status, seconds, iterations, ..."""
        out: dict[str, Any] = self.detection.detector.solve_.to_dict()
        return out

    @cached_property
    def _result(self) -> dict[str, Any]:
        return result_object(self.detection)  # every agent with its explanation

    @property
    def explanations(self) -> dict[str, dict[str, Any]]:
        """Every scored driver's explanation (``detection.explain``): ``summary`` in words and
        the numbers behind it."""
        return {a["agent_id"]: a["explanation"] for a in self._result["agents"]}

    def explanation(self, agent_id: str) -> dict[str, Any]:
        """One driver's explanation; KeyError naming it when it was not scored."""
        try:
            return self.explanations[agent_id]
        except KeyError:
            raise KeyError(f"{agent_id!r} is not among the scored drivers") from None

    @cached_property
    def label_scores(self) -> dict[str, Any] | None:
        """The flags against ``labels``: counts, precision, recall, F1 (None without labels)."""
        return label_scores(self.detection, dict(self.labels)) if self.labels else None

    def to_dict(self) -> dict[str, Any]:
        """The object ``tas detect --json`` prints (every agent with its explanation, and
        ``labels`` with the label scores when there are labels)."""
        out = dict(self._result)
        if self.label_scores is not None:
            out["labels"] = self.label_scores
        return out

    def to_frame(self) -> pd.DataFrame:
        """One row per scored driver (index ``agent_id``, order of first appearance): ``score``,
        ``flagged``, ``transitions``, ``visited_states`` (their number), ``summary`` (the
        explanation in words), and ``anomalous`` (the label) when there are labels. Needs
        pandas (the ``pandas`` extra)."""
        try:
            import pandas as pd
        except ImportError as e:
            raise ImportError(
                "to_frame needs pandas: pip install 'traffic-anomaly-service[pandas]'"
            ) from e
        d = self.detection
        ids = list(d.agent_ids)
        why = self.explanations
        cols: dict[str, Any] = {
            "score": self.scores,
            "flagged": self.scores > self.threshold,
            "transitions": np.asarray(d.n_transitions, dtype=np.int64),
            "visited_states": d.visited.sum(axis=1).astype(np.int64),
            "summary": [why[a]["summary"] for a in ids],
        }
        if self.labels:
            cols["anomalous"] = pd.array([self.labels.get(a) for a in ids], dtype="boolean")
        return pd.DataFrame(cols, index=pd.Index(ids, name="agent_id"))

    def __str__(self) -> str:
        """The table ``tas detect`` prints."""
        text = human_table(self.detection)
        return text if self.label_scores is None else f"{text}\n{label_line(self.label_scores)}"


def detect(
    observations: Source,
    labels: Mapping[str, bool] | None = None,
    *,
    format: str = "jsonl",
    import_options: ImportOptions | None = None,
    model: str | os.PathLike[str] | TransitionModel | None = None,
    eps: float | None = None,
    contamination: float | None = None,
    score: str | None = None,
    paper: bool = False,
    **params: Any,
) -> DetectionResult:
    """Detect the anomalous drivers of ``observations``, as ``tas detect`` does.

    ``observations``: a path (``format`` ``jsonl``, the default, or ``fcd``, ``highd``,
    ``ngsim`` read through ``tas import``'s readers with ``import_options``), a pandas DataFrame
    whose columns are the contract's fields, or an iterable of dicts (or
    ``observations.Observation``). ``labels`` (agent_id -> anomalous) score the flags; a
    recording's own labels are used when none are given. ``model``: a ``tas fit-model`` file (or
    a ``detection.pipeline.TransitionModel``) instead of estimating P from the observations.
    ``eps`` (a fixed threshold) or ``contamination`` (a share of drivers) replace the automatic
    threshold; ``score`` picks the measure (``chi2``, the default; ``regret``; ``distance``, the
    paper's), ``paper`` the paper's configuration; ``params`` are further keyword arguments of
    ``solver.JointIRLDetector`` (``gamma``, ``lam``, ``milp``, ``time_limit_s``, ...).

    Raises ``InputError`` / ``ObservationFileError`` naming the invalid row or line,
    ``ValueError`` when no driver can be scored, ``solver.SolveFailedError`` when the solver
    returns no usable solution.
    """
    recorded: dict[str, bool] = {}
    tracks = read_input(observations, format, import_options, recorded)
    if model is not None:
        tm = model if isinstance(model, TransitionModel) else load_model(os.fspath(model))
        cfg = with_default_filters(tm.cfg)
        tm = replace(tm, cfg=cfg)
    else:
        cfg = pipeline_for(score, paper=paper)
        tm = fit_model(tracks, cfg)
    choices = detector_choices(
        score=score, eps=eps, contamination=contamination, paper=paper, **params
    )
    found = detect_tracks(tracks, tm, cfg, choices)
    truth = dict(labels) if labels is not None else recorded
    return DetectionResult(found, truth or None)
