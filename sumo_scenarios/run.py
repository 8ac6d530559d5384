"""Running whole scenarios: to memory, to files, or batch by batch to a callback.

``in_process=False`` (the default) runs SUMO in a child process (``ScenarioProcess``);
``in_process=True`` runs it in the calling process, for worker processes of a pool that run one
simulation each (libsumo allows one open simulation per process, and daemonic pool workers
cannot start children).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from observations.record import Observation
from sumo_scenarios.batching import batches
from sumo_scenarios.config import ScenarioConfig
from sumo_scenarios.extract import to_json_line
from sumo_scenarios.simulation import SimulationStats  # no libsumo import until a run starts
from sumo_scenarios.sumocfg import SumocfgConfig

Batch = list[Observation]
BatchSink = Callable[[Sequence[Observation]], object]  # return value ignored
AnyConfig = ScenarioConfig | SumocfgConfig


def _in_process_batches(
    config: AnyConfig,
    batch_seconds: float,
    out: list[SimulationStats | None],
    labels: dict[str, bool],
) -> Iterator[Batch]:
    from sumo_scenarios.sumocfg_sim import open_simulation

    with open_simulation(config) as sim:
        yield from batches(sim.steps(), batch_seconds, config.sample_period_s)
        out.append(sim.stats())
        labels.update(sim.labels)


def stream(
    config: AnyConfig,
    on_batch: BatchSink,
    *,
    batch_seconds: float = 10.0,
    in_process: bool = False,
    progress: bool = False,
    labels: dict[str, bool] | None = None,
) -> SimulationStats | None:
    """Run the scenario, calling ``on_batch`` for each batch; returns the run's counters.
    ``labels``, when given, receives the run's ground truth (agent_id -> anomalous)."""
    bar = _progress(config, progress)
    stats: list[SimulationStats | None] = []
    truth: dict[str, bool] = {} if labels is None else labels
    try:
        if in_process:
            for batch in _in_process_batches(config, batch_seconds, stats, truth):
                on_batch(batch)
                bar(batch)
        else:
            from sumo_scenarios.process import ScenarioProcess

            with ScenarioProcess(config, batch_seconds=batch_seconds) as proc:
                for batch in proc:
                    on_batch(batch)
                    bar(batch)
                stats.append(proc.stats())
                truth.update(proc.labels())
    finally:
        bar(None)
    return stats[0] if stats else None


def _progress(config: AnyConfig, enabled: bool) -> Callable[[Batch | None], None]:
    """A tqdm bar over simulated seconds on stderr (a no-op unless enabled)."""
    if not enabled:
        return lambda batch: None
    from tqdm import tqdm

    total = None if config.seconds is None else round(config.seconds)
    bar = tqdm(total=total, unit="sim s", file=sys.stderr, dynamic_ncols=True)
    done = [0.0]

    def update(batch: Batch | None) -> None:
        if batch is None:
            bar.close()
            return
        t_end = batch[-1].t + config.sample_period_s
        bar.update(round(t_end) - round(done[0]))
        done[0] = t_end

    return update


def simulate(
    config: AnyConfig, *, in_process: bool = False
) -> tuple[list[Observation], dict[str, bool]]:
    """All observations of one run (time-ordered) and its ground-truth labels."""
    out: list[Observation] = []
    labels: dict[str, bool] = {}
    stream(config, out.extend, in_process=in_process, labels=labels)
    return out, labels


@contextmanager
def _open_out(path: str | Path) -> Iterator[IO[str]]:
    if str(path) == "-":
        yield sys.stdout
        sys.stdout.flush()
    else:
        with open(path, "w", encoding="utf-8") as f:
            yield f


def write_labels(labels: dict[str, bool], labels_path: str | Path) -> None:
    """The ground truth as a JSON object agent_id -> true when anomalous."""
    text = json.dumps(labels, indent=1)
    Path(labels_path).write_text(text + "\n", encoding="utf-8")


def simulate_to_files(
    config: AnyConfig,
    out_path: str | Path,
    labels_path: str | Path | None = None,
    *,
    in_process: bool = False,
    progress: bool = False,
    on_batch: BatchSink | None = None,
    batch_seconds: float = 10.0,
) -> SimulationStats | None:
    """Write the run's observations as JSONL (``-``: stdout) and, at its end, its labels as JSON.

    Returns the ``SimulationStats``. ``on_batch`` is also called for every batch (e.g. to post).
    """
    labels: dict[str, bool] = {}
    with _open_out(out_path) as f:

        def write(batch: Sequence[Observation]) -> None:
            f.write("".join(to_json_line(o) + "\n" for o in batch))
            if on_batch is not None:
                on_batch(batch)

        stats = stream(
            config,
            write,
            batch_seconds=batch_seconds,
            in_process=in_process,
            progress=progress,
            labels=labels,
        )
    if labels_path is not None:
        write_labels(labels, labels_path)
    return stats
