"""`tas reproduce families`: the detection benchmark over traffic families.

Every cell is one recording (family, seed, anomaly rate; ``experiments.families.data``) scored by
the detector variants and the baselines on the same drivers: those with at least
``MIN_SAMPLES`` samples (a driver seen for less than that is scored by nobody). The detector runs
exactly as ``tas detect FILE`` does (transition model and majority dwelling from the recording
itself, ``detection.result.detect_tracks``). Baselines: IsolationForest on summary features (its own
``contamination="auto"`` labels), the L1 distance of each driver's occupancy histogram to the
median driver's and a streaming Half-Space-Trees detector (PySAD) on per-sample features (both
thresholded by the label-free robust z-score fence ``mad_fence``).

Writes ``cells.jsonl`` (one line per cell, appended as cells finish: a rerun with the same
``--out`` resumes), ``results.json`` (rows ``{family, source, kind, method, anomaly_rate, auc,
accuracy, f1, ...}``), ``table.md`` and ``families.png``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import gzip
import json
import multiprocessing as mp
import pickle
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.families.data import RATES, Family, all_families, quick_families
from solver.thresholds import mad_fence

MIN_SAMPLES = 20  # samples a driver needs to be scored by any method [samples of 1 s]
DEFAULT = "IRL default"
REGRET = "IRL regret"  # the regret under R_0 on the paper's states
PAPER = "paper's distance"
BASELINES = ("IsolationForest", "occupancy distance", "PySAD HST")


@dataclass(frozen=True)
class Cell:
    family: Family
    seed: int
    rate: float

    @property
    def key(self) -> str:
        return f"{self.family.name}|{self.seed}|{self.rate:g}"


def variants() -> dict[str, tuple[Any, dict[str, Any]]]:
    """Detector variants scored on every cell: name -> (pipeline config; keyword arguments of
    ``JointIRLDetector``, {} for its default): the default (the robust chi-square score on
    headway states), the regret under R_0 and the paper's distance, both on the paper's
    states. Variants that lost are gone; their numbers stay in docs/results.md."""
    from detection.defaults import DEFAULT_PIPELINE, PAPER_STATES_PIPELINE
    from solver import PAPER as PAPER_SETTINGS

    return {
        DEFAULT: (DEFAULT_PIPELINE, {}),
        REGRET: (PAPER_STATES_PIPELINE, {"score": "regret"}),
        PAPER: (PAPER_STATES_PIPELINE, dict(PAPER_SETTINGS)),
    }


def _row(
    cell: Cell,
    method: str,
    y: NDArray[np.int64],
    s: NDArray[np.float64],
    pred: NDArray[np.int64],
    **extra: Any,
) -> dict[str, Any]:
    from detection.metrics import accuracy_f1, best_f1, roc_auc

    acc, f1 = accuracy_f1(y, pred)
    ranking = [float(v) if np.isfinite(v) else None for v in np.asarray(s, dtype=np.float64)]
    return {
        "family": cell.family.name,
        "source": cell.family.source,
        "kind": cell.family.kind,
        "seconds": cell.family.seconds,
        "seed": cell.seed,
        "method": method,
        "anomaly_rate": cell.rate,
        "auc": roc_auc(y, s),
        "accuracy": acc,
        "f1": f1,
        "f1_best": best_f1(y, s),
        "agents": int(y.size),
        "anomalous": int(y.sum()),
        "y": y.astype(int).tolist(),
        "score": ranking,
        **extra,
    }


def methods() -> list[str]:
    """Every method a cell is scored with."""
    return [*variants(), *BASELINES]


def recorded(cell: Cell, keep: Path | None = None) -> tuple[list[Any], dict[str, bool]]:
    """The cell's observations and labels: read from ``keep`` when a previous run kept them
    there, else recorded (and kept there when ``keep`` is given). The file is named by the
    cell alone: a recording kept before a change to a simulator is reused as it is."""
    from experiments.families.data import record

    if keep is None:
        return record(cell.family, cell.seed, cell.rate)
    path = keep / (cell.key.replace("/", "_").replace("|", "_") + ".pkl.gz")
    if path.exists():
        with gzip.open(path, "rb") as f:
            obs, labels = pickle.load(f)  # written by this function: a local, trusted cache
        return obs, labels
    obs, labels = record(cell.family, cell.seed, cell.rate)
    keep.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with gzip.open(tmp, "wb", compresslevel=3) as f:
        pickle.dump((obs, labels), f, protocol=pickle.HIGHEST_PROTOCOL)
    tmp.replace(path)  # whole or absent: a run stopped mid-write leaves no torn file
    return obs, labels


def score_cell(
    cell: Cell, skip: frozenset[str] = frozenset(), keep: Path | None = None
) -> list[dict[str, Any]]:
    """Record one cell (or read it from ``keep``, ``recorded``) and score it with every variant
    and baseline not in ``skip`` (a worker's entry point; ``skip``: the methods a previous run
    already scored on this cell)."""
    from detection.pipeline import fit_model
    from detection.result import detect_tracks
    from detection.tracks import tracks_from_observations
    from experiments import baselines as bl
    from solver import SolveFailedError

    t0 = time.perf_counter()
    obs, labels = recorded(cell, keep)
    tracks = [tr for tr in tracks_from_observations(obs) if len(tr) >= MIN_SAMPLES]
    y = np.array([int(labels.get(tr.agent_id, False)) for tr in tracks], dtype=np.int64)
    sim_s = time.perf_counter() - t0  # recording it, or reading the kept recording
    rows: list[dict[str, Any]] = []
    for name, (pipe, kw) in variants().items():
        if name in skip:
            continue
        t1 = time.perf_counter()
        model = fit_model(tracks, pipe)
        try:
            det = detect_tracks(tracks, model, pipe, kw)
        except SolveFailedError:
            zero = np.zeros(y.size)
            rows.append(_row(cell, name, y, zero, zero.astype(np.int64), status="failed"))
            continue
        pos = {a: k for k, a in enumerate(det.agent_ids)}
        idx = np.array([pos.get(tr.agent_id, -1) for tr in tracks])
        d, at = det.detector, np.maximum(idx, 0)
        s = np.where(idx >= 0, np.asarray(d.scores_)[at], -np.inf)
        pred = np.where(idx >= 0, np.asarray(d.labels_)[at], 0)
        extra: dict[str, Any] = {"threshold": float(d.threshold_)}  # re-thresholds without a solve
        if getattr(d, "regret_", None) is not None:  # the signed regret its threshold reads
            reg = np.asarray(d.regret_)[at]
            active = (idx >= 0) & (np.asarray(d.block_of_)[at] >= 0)
            extra["regret"] = [float(v) if a else None for v, a in zip(reg, active, strict=True)]
        rows.append(
            _row(
                cell,
                name,
                y,
                s,
                pred.astype(np.int64),
                status=str(d.solve_.status),
                solve_s=time.perf_counter() - t1,
                sim_s=sim_s,
                **extra,
            )
        )
    seed = cell.seed * 7919 + int(round(cell.rate * 100))
    if "IsolationForest" not in skip:
        s_if = bl.isolation_forest_scores(tracks, seed)
        rows.append(_row(cell, "IsolationForest", y, s_if, bl.isolation_forest(tracks, seed)))
    for name, f in (
        ("occupancy distance", bl.occupancy_distance_scores),
        ("PySAD HST", bl.streaming_scores),
    ):
        if name in skip:
            continue
        s = np.asarray(f(tracks, seed), dtype=np.float64)
        rows.append(_row(cell, name, y, s, (s > mad_fence(s)).astype(np.int64)))
    return rows


class CellsFailed(RuntimeError):
    """Cells that failed on every attempt (on a Ray cluster); the others are in cells.jsonl."""


def _scored(
    todo: list[Cell], have: dict[str, frozenset[str]], keep: Path | None, jobs: int, ray: bool
) -> Iterator[tuple[Cell, list[dict[str, Any]] | Any]]:
    """``(cell, rows)`` as cells finish: ``jobs`` at a time in fresh processes, or as Ray
    tasks on the cluster this process joined (``experiments.ray_tasks``: retried, and a
    cell that failed every attempt comes back as its ``TaskFailed``)."""
    calls = [(c, have.get(c.key, frozenset()), keep) for c in todo]
    if ray:
        from experiments.ray_tasks import run_tasks

        for i, value in run_tasks(score_cell, calls):
            yield todo[i], value
        return
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, max_tasks_per_child=1) as ex:
        futs = {ex.submit(score_cell, *args): args[0] for args in calls}
        for fut in cf.as_completed(futs):
            yield futs[fut], fut.result()


def run_cells(
    cells: list[Cell], out: Path, jobs: int, keep: Path | None = None, ray: bool = False
) -> list[dict[str, Any]]:
    """Score what ``out/cells.jsonl`` lacks (whole cells, or methods added since a cell was
    scored), ``jobs`` at a time in fresh processes (``ray``: as tasks on the Ray cluster this
    process joined); a later line of a cell replaces earlier ones. ``keep``: where recordings
    are kept (``recorded``). Raises CellsFailed naming the cells that failed every attempt,
    after the others are written."""
    from tqdm import tqdm

    path = out / "cells.jsonl"
    done: dict[str, list[dict[str, Any]]] = {}
    if path.exists():
        for line in path.read_text(encoding="utf-8").splitlines():
            rec = json.loads(line)
            done[rec["key"]] = rec["rows"]
    wanted = set(methods())
    have = {k: frozenset(r["method"] for r in rows) for k, rows in done.items()}
    todo = [c for c in cells if not wanted <= have.get(c.key, frozenset())]
    failed: list[str] = []
    with (
        path.open("a", encoding="utf-8") as f,
        tqdm(total=len(todo), desc="cells", file=sys.stderr, disable=not todo) as bar,
    ):
        for c, rows in _scored(todo, have, keep, jobs, ray):
            bar.update()
            if not isinstance(rows, list):  # a TaskFailed
                failed.append(f"{c.key}: failed {rows.attempts} times: {rows.error}")
                continue
            done[c.key] = done.get(c.key, []) + rows
            f.write(json.dumps({"key": c.key, "rows": done[c.key]}) + "\n")
            f.flush()
            bar.set_postfix_str(c.family.name)
    if failed:
        raise CellsFailed("; ".join(failed))
    return [r for c in cells for r in done[c.key] if r["method"] in wanted]


def main(args: argparse.Namespace) -> int:
    from experiments.families.report import write_outputs

    fams = quick_families() if args.quick else all_families()
    if args.sources:
        fams = [f for f in fams if f.source in args.sources.split(",")]
    runs = args.runs if args.runs is not None else (1 if args.quick else 2)
    seeds = [args.seed * 100 + k for k in range(runs)]
    cells = [Cell(f, s, r) for f in fams for s in seeds for r in RATES]
    out = Path(args.out or "out/families")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    keep = Path(args.recordings) if getattr(args, "recordings", None) else None
    address = getattr(args, "ray", None)
    if address is not None:
        from service.solving.cluster import ClusterError, join

        try:
            join(address)
        except ClusterError as e:
            print(f"tas reproduce families: {e}", file=sys.stderr)
            return 2
    try:
        rows = run_cells(cells, out, args.jobs or mp.cpu_count(), keep, ray=address is not None)
    except CellsFailed as e:
        print(
            f"tas reproduce families: cells failed (the others are in {out}/cells.jsonl; "
            f"a rerun with the same --out retries them): {e}",
            file=sys.stderr,
        )
        return 1
    write_outputs(rows, out, command=_command(args), seconds=time.perf_counter() - t0)
    print((out / "table.md").read_text(encoding="utf-8"))
    return 0


def _command(args: argparse.Namespace) -> str:
    parts = ["tas reproduce families", f"--seed {args.seed}"]
    if args.quick:
        parts.append("--quick")
    if args.runs is not None:
        parts.append(f"--runs {args.runs}")
    if getattr(args, "sources", None):
        parts.append(f"--sources {args.sources}")
    return " ".join(parts)
