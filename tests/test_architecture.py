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
RAY_IMPORTERS = {"solver/ray_batches.py", "service/cluster.py", "experiments/ray_tasks.py"}
PACKAGES = (
    "observations",
    "solver",
    "sumo_scenarios",
    "detection",
    "service",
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
