"""Imports flow one way (README, Architecture): the CLI on top, one detection path below it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "solver": {"detection", "service", "tas", "experiments", "sumo_scenarios", "observations"},
    "detection": {"service", "tas", "experiments", "sumo_scenarios"},
    "service": {"tas", "experiments"},
    # the Python face reads the detection and the record; it starts `tas serve` as a program
    "traffic_anomaly": {"service", "tas", "experiments", "sumo_scenarios"},
    "sumo_scenarios": {"service", "tas", "experiments", "detection"},
    # the observation record belongs to no source: the simulator, the importers and the service
    # all build it, and the detection reads it
    "observations": {"sumo_scenarios", "solver", "detection", "service", "tas", "experiments"},
}


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_a_package_imports_nothing_above_it(package: str) -> None:
    bad = {
        f"{p.relative_to(ROOT)}: {m}"
        for p in (ROOT / package).rglob("*.py")
        for m in _imports(p) & FORBIDDEN[package]
    }
    assert not bad


# Ray is an optional extra: only these import it (each only when --ray is given; the
# service's and the CLI's subprocess tests check that nothing else loads it)
RAY_IMPORTERS = {"solver/ray_batches.py", "service/solving/cluster.py", "experiments/ray_tasks.py"}
PACKAGES = (
    "observations",
    "solver",
    "sumo_scenarios",
    "detection",
    "service",
    "traffic_anomaly",
    "tas",
    "experiments",
)


def test_only_the_ray_modules_import_ray() -> None:
    found = {
        str(p.relative_to(ROOT))
        for package in PACKAGES
        for p in (ROOT / package).rglob("*.py")
        if "ray" in _imports(p)
    }
    assert found == RAY_IMPORTERS


# experiments/: one subpackage per study, the pieces they share beside them
STUDIES = {"case_a", "case_b", "families"}
SHARED = {"__init__.py", "baselines.py", "cli.py", "plotting.py", "ray_tasks.py"}


def _modules(path: Path) -> set[str]:
    """Every module ``path`` imports (also inside functions), ``from P import m`` as ``P.m``."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            base = ROOT.joinpath(*node.module.split("."))
            subs = {a.name for a in node.names if (base / f"{a.name}.py").is_file()}
            out |= {f"{node.module}.{s}" for s in subs} if subs else {node.module}
    return out


# service/: grouped by role; the API reads the solving side, which reads the ingest side, and
# never the other way round. The modules at the top (settings, metrics, cli, server) are
# shared by all three.
SERVICE_PARTS = {"ingest", "solving", "api"}
SERVICE_TOP = {"__init__.py", "cli.py", "metrics.py", "server.py", "settings.py"}
SERVICE_BELOW = {"ingest": set(), "solving": {"ingest"}, "api": {"ingest", "solving"}}


def _service_part(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "service" else None


def test_service_is_its_three_parts_and_the_shared_modules() -> None:
    top = ROOT / "service"
    assert {p.name for p in top.iterdir() if p.suffix == ".py"} == SERVICE_TOP
    assert {p.name for p in top.iterdir() if (p / "__init__.py").is_file()} == SERVICE_PARTS


@pytest.mark.parametrize("part", sorted(SERVICE_PARTS))
def test_a_service_part_imports_only_the_parts_below_it(part: str) -> None:
    allowed = SERVICE_BELOW[part] | {part}
    bad = {
        f"{p.relative_to(ROOT)}: {m}"
        for p in (ROOT / "service" / part).rglob("*.py")
        for m in _modules(p)
        if _service_part(m) in SERVICE_PARTS - allowed
    }
    assert not bad


def test_the_shared_service_modules_load_neither_solving_nor_api() -> None:
    # settings and metrics are imported by every part, ingest included: at module level they
    # import nothing above ingest (inside a function, or for the type checker only, they may)
    bad = set()
    for name in ("settings.py", "metrics.py"):
        tree = ast.parse((ROOT / "service" / name).read_text(encoding="utf-8"))
        for node in tree.body:
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                part = _service_part(node.module)
                if part in SERVICE_PARTS and part != "ingest":
                    bad.add(f"{name}: {node.module}")
    assert not bad


def _study(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 and parts[0] == "experiments" else None


def test_experiments_is_one_subpackage_per_study_and_the_shared_pieces() -> None:
    top = ROOT / "experiments"
    assert {p.name for p in top.iterdir() if p.suffix == ".py"} == SHARED
    packages = {p.name for p in top.iterdir() if (p / "__init__.py").is_file()}
    assert packages == STUDIES
    assert not list(top.glob("*/*/*.py"))  # one level of subpackages


@pytest.mark.parametrize("study", sorted(STUDIES))
def test_a_study_imports_no_other_study(study: str) -> None:
    bad = {
        f"{p.relative_to(ROOT)}: {m}"
        for p in (ROOT / "experiments" / study).rglob("*.py")
        for m in _modules(p)
        if _study(m) not in (None, study)
    }
    assert not bad


def test_the_shared_experiment_modules_import_no_study() -> None:
    # the CLI dispatches to the studies' entry points; nothing else shared depends on a study
    bad = {
        f"{name}: {m}"
        for name in SHARED - {"cli.py"}
        for m in _modules(ROOT / "experiments" / name)
        if _study(m) is not None
    }
    assert not bad


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import circle in ``graph`` (module -> modules it imports), or [] when there is none."""
    done: set[str] = set()

    def visit(node: str, path: list[str]) -> list[str]:
        if node in path:
            return path[path.index(node) :] + [node]
        if node in done:
            return []
        for nxt in sorted(graph.get(node, ())):
            found = visit(nxt, [*path, node])
            if found:
                return found
        done.add(node)
        return []

    for start in sorted(graph):
        found = visit(start, [])
        if found:
            return found
    return []


def test_cycle_finds_a_circle_and_only_a_circle() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) == []


def test_no_import_circle_in_experiments() -> None:
    # lazy imports and TYPE_CHECKING imports count: a circle is a circle in the design
    graph = {
        ".".join(p.relative_to(ROOT).with_suffix("").parts): {
            m for m in _modules(p) if m.startswith("experiments.")
        }
        for p in (ROOT / "experiments").rglob("*.py")
    }
    assert _cycle(graph) == []


# traffic_anomaly's client side (the HTTP client, the local service, the pytest plugin) is what
# producers and the posting tools import: it loads no detector (the package's __init__ loads
# its names lazily, which tests/traffic_anomaly/test_offline.py checks in a fresh interpreter)
DETECTOR_SIDE = {"offline.py", "inputs.py"}
HEAVY = {"detection", "solver", "numpy", "scipy", "pandas", "highspy"}


def test_the_client_side_of_traffic_anomaly_loads_no_detector() -> None:
    top = ROOT / "traffic_anomaly"
    client_side = {p.name for p in top.glob("*.py")} - DETECTOR_SIDE - {"__init__.py"}
    assert client_side >= {"client.py", "local.py", "pytest_plugin.py"}
    bad = {
        f"{name}: {m}"
        for name in sorted(client_side)
        for m in _modules(top / name)
        if m.split(".")[0] in HEAVY
        or m in {f"traffic_anomaly.{n.removesuffix('.py')}" for n in DETECTOR_SIDE}
    }
    assert not bad


def test_outside_traffic_anomaly_only_its_client_side_is_imported() -> None:
    allowed = {"traffic_anomaly.client", "traffic_anomaly.errors", "traffic_anomaly.responses"}
    bad = {
        f"{p.relative_to(ROOT)}: {m}"
        for package in PACKAGES
        if package != "traffic_anomaly"
        for p in (ROOT / package).rglob("*.py")
        for m in _modules(p)
        if m.split(".")[0] == "traffic_anomaly" and m not in allowed
    }
    assert not bad
