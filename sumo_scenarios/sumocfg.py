"""A user's SUMO configuration (``.sumocfg``) as a scenario: settings and checks (pure, no SUMO).

``read_sumocfg`` reads what the service needs to know before SUMO starts: the network (the live
page draws its lanes), the route files, the time span and the step length. Every problem is an
error naming the file: a missing or unreadable configuration, one that is not XML, a network or
route file it names that does not exist. SUMO reads the file again itself when the run starts
(``sumo -c FILE``), with everything else in it (additional files, outputs, its own options).

SUMO accepts an option anywhere below the root element (the sections ``input``, ``time``, ...
only group them), as ``<net-file value="..."/>``; relative paths are relative to the
configuration's directory.

Labels: with ``anomalous_vtype`` (a glob on vehicle type ids, ``fnmatch.fnmatchcase``: case
sensitive, as SUMO's ids), a vehicle is anomalous when the id of its type matches; a vehicle
whose type was drawn from a ``vTypeDistribution`` has the id of the type drawn.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from fnmatch import fnmatchcase
from pathlib import Path

SUMO_DEFAULT_STEP_S = 1.0  # SUMO's --step-length default [s]
_ROOTS = ("configuration", "sumoConfiguration")


class SumocfgError(ValueError):
    """The configuration cannot be run; the message names the file."""


@dataclass(frozen=True)
class SumocfgFiles:
    """What a ``.sumocfg`` says about its files and times."""

    path: Path
    net_file: Path
    route_files: tuple[Path, ...]
    begin_s: float  # simulation start [s]
    end_s: float | None  # simulation end [s]; None: until no vehicle is left
    step_length_s: float  # [s]


def _option(root: ET.Element, name: str) -> str | None:
    for el in root.iter(name):
        value = el.get("value")
        if value is not None:
            return value.strip()
    return None


def _seconds(path: Path, name: str, text: str) -> float:
    """A SUMO time value: seconds, or h:m:s / d:h:m:s."""
    try:
        parts = [float(p) for p in text.split(":")]
    except ValueError:
        raise SumocfgError(f"{path}: {name} {text!r} is not a time") from None
    value = 0.0
    for p, unit in zip(reversed(parts), (1.0, 60.0, 3600.0, 86400.0), strict=False):
        value += p * unit
    if len(parts) > 4 or not math.isfinite(value):
        raise SumocfgError(f"{path}: {name} {text!r} is not a time")
    return value


def _existing(path: Path, name: str, value: str) -> Path:
    file = Path(value)
    file = file if file.is_absolute() else path.parent / file
    if not file.is_file():
        raise SumocfgError(f"{path}: {name} {file} does not exist")
    return file


def read_sumocfg(path: str | Path) -> SumocfgFiles:
    """Parse and check a SUMO configuration; raises SumocfgError naming the file."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise SumocfgError(f"{path}: cannot read the SUMO configuration: {exc.strerror}") from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise SumocfgError(f"{path}: not a SUMO configuration (XML: {exc})") from None
    if root.tag not in _ROOTS:
        raise SumocfgError(f"{path}: root element <{root.tag}>, expected <configuration>")
    net = _option(root, "net-file")
    if not net:
        raise SumocfgError(f"{path}: no net-file")
    routes = [r for r in (_option(root, "route-files") or "").split(",") if r.strip()]
    begin = _option(root, "begin")
    end = _option(root, "end")
    step = _option(root, "step-length")
    step_s = SUMO_DEFAULT_STEP_S if step is None else _seconds(path, "step-length", step)
    if not step_s > 0:
        raise SumocfgError(f"{path}: step-length must be > 0, got {step}")
    end_s = None if end is None else _seconds(path, "end", end)
    return SumocfgFiles(
        path=path,
        net_file=_existing(path, "net-file", net),
        route_files=tuple(_existing(path, "route file", r.strip()) for r in routes),
        begin_s=0.0 if begin is None else _seconds(path, "begin", begin),
        end_s=None if end_s is None or end_s < 0 else end_s,  # SUMO: end -1 means none
        step_length_s=step_s,
    )


@dataclass(frozen=True)
class SumocfgConfig:
    """One run of a user's ``.sumocfg``. Observation times ``t`` are the simulation time minus
    the configuration's begin minus ``warmup_s`` [s]; samples at t in [0, ``seconds``)."""

    sumocfg: str
    seconds: float | None = None  # recorded duration [s]; None: until the configuration ends
    seed: int | None = None  # SUMO's --seed; None: the configuration's own
    anomalous_vtype: str | None = None  # glob on vType ids: matching vehicles are anomalous
    sample_period_s: float = 1.0  # one observation per vehicle every this [s]
    warmup_s: float = 0.0  # simulated before recording starts [s]
    leader_range_m: float = 200.0  # leaders farther (bumper to bumper) are no leader [m]
    step_length_s: float | None = None  # SUMO step [s]; None: the configuration's

    def __post_init__(self) -> None:
        def check(name: str, ok: bool, what: str) -> None:
            if not ok:
                raise ValueError(f"SumocfgConfig.{name} {what}, got {getattr(self, name)!r}")

        s = self.seconds
        check("seconds", s is None or (math.isfinite(s) and s > 0), "must be None or > 0")
        seed = self.seed
        check("seed", seed is None or 0 <= seed < 2**31, "must be None or in [0, 2^31)")
        pattern = self.anomalous_vtype
        check(
            "anomalous_vtype",
            pattern is None or 1 <= len(pattern) <= 200,
            "must be None or a glob of 1-200 characters",
        )
        check("warmup_s", math.isfinite(self.warmup_s) and self.warmup_s >= 0, "must be >= 0")
        check("leader_range_m", self.leader_range_m > 0, "must be > 0")
        step = self.step_length_s
        check(
            "step_length_s",
            step is None or 0.001 <= step <= 60.0,
            "must be None or in [0.001, 60] s",
        )
        step = self.step_s
        for name in ("sample_period_s", "warmup_s"):
            ratio = getattr(self, name) / step
            check(
                name,
                abs(ratio - round(ratio)) < 1e-6 and (ratio >= 1 - 1e-9 or name == "warmup_s"),
                f"must be a multiple of the step length ({step:g} s)",
            )

    @property
    def files(self) -> SumocfgFiles:
        """The configuration's files and times (read and checked again)."""
        return read_sumocfg(self.sumocfg)

    @property
    def step_s(self) -> float:
        """The step length the run uses [s]."""
        return self.files.step_length_s if self.step_length_s is None else self.step_length_s

    @property
    def net_file(self) -> str:
        """The network the configuration names (the live page draws its lanes)."""
        return str(self.files.net_file)

    def is_anomalous(self, vtype_id: str) -> bool | None:
        """The label of a vehicle of type ``vtype_id``; None without ``anomalous_vtype``."""
        if self.anomalous_vtype is None:
            return None
        return fnmatchcase(vtype_id, self.anomalous_vtype)
