"""One solve of the service: the window's counts through ``detection.fitting``, and its answer.

The worker (``service.solving.worker``) decides when to solve and what to publish; here is what one
solve is: the agents scored by the one rule of ``detection.pipeline.scored_agents`` (the pipeline of
``WindowSettings.pipeline``), the detector's keyword arguments from ``detection.fitting`` with
the service's solve options, the fit by ``detection.fitting.fit_counts`` (``tas detect``'s path)
and the published ``DetectionResult`` built from the fitted detector.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from detection.fitting import Detection
from detection.fitting import detector_kwargs as fitting_kwargs
from service.ingest.store import StoreSnapshot
from service.settings import Settings
from service.solving.flags import FlagTracker
from service.solving.results import (
    AgentResult,
    DetectionResult,
    SolveSummary,
    WindowInfo,
    make_result,
)
from solver.thresholds import threshold_choice

# explain_agents's signature at the worker: (P, Q, flagged=, threshold=, flag_scores=) -> words
Explain = Callable[..., list[dict[str, Any]]]


def detector_kwargs(settings: Settings) -> dict[str, Any]:
    """Keyword arguments of ``JointIRLDetector``: ``detection.fitting.detector_kwargs`` with the
    settings' detection choices (gamma, lambda, threshold rule, as ``tas detect --gamma --lam
    --eps --contamination``) and the service's solve options (the partial program, warm start,
    time limit, HiGHS method)."""
    s, th = settings.solver, settings.threshold
    choices = {
        "gamma": s.gamma,
        "lam": s.lam,
        "threshold": threshold_choice(th.eps, th.contamination),
    }
    solve = {
        "problem": "partial",
        "time_limit_s": s.time_limit_s,
        "warm_start": s.warm_start,
        "solver": s.method,
    }
    return fitting_kwargs(choices, solve=solve)


def reference_dwelling(path: str | None, states: tuple[str, ...]) -> NDArray[np.float64] | None:
    """The training dwelling of the model file ``path`` (``TAS_SOLVER__DWELLING_MODEL``), None
    without a path; raises ValueError naming the setting when the file is unreadable, has no
    dwelling or other states than the service's."""
    if path is None:
        return None
    from detection.pipeline import ModelFileError, load_model

    where = f"TAS_SOLVER__DWELLING_MODEL: {path}"
    try:
        model = load_model(path)
    except FileNotFoundError:
        raise ValueError(f"{where}: no such file") from None
    except (ModelFileError, OSError) as e:
        raise ValueError(f"{where}: {e}") from None
    if tuple(model.cfg.disc.state_labels()) != states:
        raise ValueError(f"{where}: its states are not the service's ({len(states)} states)")
    if model.dwelling is None:
        raise ValueError(f"{where}: the file has no dwelling (refit it with `tas fit-model`)")
    return model.dwelling


def window_end(snap: StoreSnapshot) -> float:
    """The window's newest sample time [s] (0 for an empty window)."""
    return float(snap.window_end) if snap.window_end is not None else 0.0


def answer(
    found: Detection,
    snap: StoreSnapshot,
    summary: SolveSummary,
    flags: FlagTracker,
    explain: Explain,
) -> DetectionResult:
    """The published answer of the fit ``found`` made on the snapshot ``snap``: the stable flags
    (``flags``, updated here), and the words behind every score (``explain``, against them)."""
    det = found.detector
    rows = found.rows
    scores = np.asarray(det.scores_, dtype=np.float64)
    rewards = np.asarray(det.reported_rewards_, dtype=np.float64)
    slack = np.asarray(getattr(det, "slack_", np.zeros(len(rows))), dtype=np.float64)
    ids = found.agent_ids
    fl = flags.update(ids, scores, float(det.threshold_), window_end(snap), snap.first_t[rows])
    why = explain(
        found.P, found.counts, flagged=fl.flagged, threshold=fl.threshold, flag_scores=fl.scores
    )
    agents = [
        AgentResult(
            agent_id=ids[k],
            distance=float(scores[k]),
            flagged=bool(fl.flagged[k]),
            visited=tuple(int(s) for s in np.flatnonzero(found.visited[k])),
            reward=tuple(float(x) for x in rewards[k]),
            slack=float(slack[k]),
            samples=int(snap.samples[i]),
            transitions=int(found.n_transitions[k]),
            last_t=float(snap.last_t[i]),
            score=float(fl.scores[k]),
            flagged_since=fl.flagged_since[k],
            history=fl.history[k],
            explanation=why[k],
        )
        for k, i in enumerate(rows.tolist())
    ]
    window = WindowInfo(
        snap.window_start, snap.window_end, len(rows), snap.n_transitions, snap.taken_at
    )
    return make_result(
        states=tuple(found.state_labels),
        r0=np.asarray(det.reported_r0_),
        threshold=fl.threshold,
        metric=found.metric,  # the agents' "distance" fields carry these scores
        agents=agents,
        window=window,
        solve=summary,
    )
