"""Structure of docker-compose.yml and the Dockerfile (no Docker engine runs here)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml

from tas.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    data = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    assert isinstance(data, dict)
    return data


def _parse_tas(command: list[str]) -> Any:
    assert command[0] == "tas", command
    return build_parser().parse_args(command[1:])  # SystemExit on an unknown option


def test_services_and_their_commands_are_real_tas_commands(compose: dict[str, Any]) -> None:
    services = compose["services"]
    assert set(services) >= {"api", "scenario"}
    api = _parse_tas(services["api"]["command"])
    assert api.command == "serve" and api.no_scenario and api.host == "0.0.0.0"
    sim = _parse_tas(services["scenario"]["command"])
    assert sim.command == "simulate"
    post = sim.post
    assert post == f"http://api:{api.port}", "the scenario must post to the api service's port"
    # restarted on failure, it posts from t = 0 again: one fixed name makes that its next run
    assert services["scenario"]["restart"] == "on-failure" and sim.source


def test_api_port_healthcheck_and_dependency(compose: dict[str, Any]) -> None:
    api = compose["services"]["api"]
    port = _parse_tas(api["command"]).port
    assert f"{port}:{port}" in api["ports"]
    test = api["healthcheck"]["test"]
    assert test[0] == "CMD" and any(f"127.0.0.1:{port}/healthz" in part for part in test)
    for key in ("interval", "timeout", "retries"):
        assert key in api["healthcheck"]
    dep = compose["services"]["scenario"]["depends_on"]
    assert dep["api"]["condition"] == "service_healthy"
    # the scenario reuses the image the api service builds
    assert compose["services"]["scenario"]["image"] == api["image"]


def test_dockerfile_builds_the_package(compose: dict[str, Any]) -> None:
    build = compose["services"]["api"]["build"]
    dockerfile = ROOT / build["context"] / build["dockerfile"]
    assert dockerfile.is_file()
    text = dockerfile.read_text()
    assert re.search(r"^FROM python:3\.11-slim\s*$", text, re.M)
    assert re.search(r"^RUN pip install \.\s*$", text, re.M)
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    copied = set(re.findall(r"^COPY (\S+) ", text, re.M))
    for pkg in pyproject["tool"]["hatch"]["build"]["targets"]["wheel"]["packages"]:
        assert pkg in copied, f"the Dockerfile does not copy package {pkg}"
        assert (ROOT / pkg).is_dir()
    assert pyproject["project"]["readme"] in " ".join(re.findall(r"^COPY (.+)$", text, re.M))
    cmd = re.search(r"^CMD (\[.*\])\s*$", text, re.M)
    assert cmd is not None
    args = _parse_tas(yaml.safe_load(cmd.group(1)))
    assert args.command == "serve" and args.host == "0.0.0.0"
    # tas serve persists by default: its data dir must be one the image's user can write
    user = re.findall(r"^USER (\S+)\s*$", text, re.M)[-1]
    data_dir = re.search(r"^ENV TAS_DATA_DIR=(\S+)\s*$", text, re.M)
    assert data_dir is not None, "TAS_DATA_DIR defaults to the working directory, owned by root"
    assert re.search(rf"^RUN mkdir {data_dir.group(1)} && chown {user}:{user} ", text, re.M)


def test_dockerignore_keeps_the_sources() -> None:
    ignored = {line.strip() for line in (ROOT / ".dockerignore").read_text().splitlines()}
    for needed in ("solver", "sumo_scenarios", "service", "tas", "pyproject.toml", "README.md"):
        assert needed not in ignored
