"""Traffic families of the detection benchmark: who drives, on which road, in which simulator.

A *family* is one source of traffic and one kind of anomalous driver:

- ``ring``: the project's SUMO ring (IDM + MOBIL decided in Python, ``sumo_scenarios``) at three
  densities (60, 105, 160 vehicles on 3 km x 3 lanes) and two recording lengths (150 s, 600 s);
- ``open-road``: SUMO's own driver models (IDM + LC2013, Krauss + SL2015) on a motorway with on-
  and off-ramps, so drivers enter and leave mid-recording (``sumo_scenarios.open_road``);
- ``highway-env``: an independent simulator's IDM and MOBIL vehicles
  (``experiments.families.highway``).

Anomaly kinds everywhere: ``cautious``, ``aggressive`` and ``erratic`` (normal gaps and erratic
speed keeping, with eager lane changes on the ring and the open road: neither of the other
two). Each simulator's kinds are set by its own parameters (the modules' docstrings have the
tables). ``record`` runs one recording; SUMO
families run in a fresh spawned process (libsumo holds one simulation per process).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from observations.record import Observation

KINDS = ("cautious", "aggressive", "erratic")
RATES = (0.1, 0.2, 0.3, 0.4)
SOURCES = ("ring", "open-road", "highway-env")


@dataclass(frozen=True)
class Family:
    """One family: ``source`` (the leave-one-out group), the anomaly ``kind``, the recorded
    ``seconds`` and the source's own parameters ``params``."""

    source: str
    kind: str
    seconds: float
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        extra = "-".join(str(v) for v in self.params.values())
        return f"{self.source}{'-' + extra if extra else ''}/{self.kind}/{self.seconds:g}s"


def all_families() -> list[Family]:
    """Every family of the full benchmark (27)."""
    out: list[Family] = []
    for kind in KINDS:
        for n in (60, 105, 160):
            for seconds in (150.0, 600.0):
                out.append(Family("ring", kind, seconds, {"n": n}))
        for models in ("IDM+LC2013", "Krauss+SL2015"):
            out.append(Family("open-road", kind, 300.0, {"models": models}))
        out.append(Family("highway-env", kind, 150.0, {}))
    return out


def quick_families() -> list[Family]:
    """A subset that runs in a few minutes: one family of every source per kind."""
    out: list[Family] = []
    for kind in KINDS:
        out.append(Family("ring", kind, 150.0, {"n": 105}))
        out.append(Family("open-road", kind, 150.0, {"models": "IDM+LC2013"}))
        out.append(Family("highway-env", kind, 150.0, {}))
    return out


def record(family: Family, seed: int, rate: float) -> tuple[list[Observation], dict[str, bool]]:
    """One recording of ``family`` with anomaly share ``rate``: observations and labels.

    Call in a fresh process for the SUMO sources (``experiments.families`` does).
    """
    if family.source == "ring":
        from sumo_scenarios.config import ScenarioConfig
        from sumo_scenarios.run import simulate

        cfg = ScenarioConfig(
            seconds=family.seconds,
            seed=seed,
            anomaly_rate=rate,
            anomaly_profile=family.kind,  # type: ignore[arg-type]
            n_vehicles=int(family.params["n"]),
        )
        return simulate(cfg, in_process=True)
    if family.source == "open-road":
        from sumo_scenarios.open_road import OpenRoadConfig, record_open_road

        follow, change = str(family.params["models"]).split("+")
        road = OpenRoadConfig(
            seed=seed,
            seconds=family.seconds,
            anomaly_rate=rate,
            anomaly_kind=family.kind,
            car_follow=follow,
            lane_change=change,
        )
        return record_open_road(road)
    if family.source == "highway-env":
        from experiments.families.highway import record as record_highway

        return record_highway(seed, rate, family.kind, seconds=family.seconds)
    raise ValueError(f"unknown source {family.source!r}; expected one of {SOURCES}")
