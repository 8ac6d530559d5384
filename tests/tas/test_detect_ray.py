"""`tas detect --ray`: an unreachable cluster is a one-line error naming it; with a cluster,
stdout still holds the JSON result only."""

from __future__ import annotations

import json
import socket
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from tas_synth import synth_lines
from test_detect import tas


@pytest.fixture
def obs_file(rng: np.random.Generator, write_jsonl: Callable[..., Path]) -> Path:
    return write_jsonl(synth_lines(rng, 12, 60, anomalous={2, 7}))


def test_an_unreachable_cluster_is_an_error_naming_it(obs_file: Path) -> None:
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = tas("detect", str(obs_file), "--ray", f"127.0.0.1:{port}")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith(f"tas detect: error: the Ray cluster at '127.0.0.1:{port}'")


@pytest.mark.slow
def test_with_a_local_cluster_stdout_is_the_json_result_only(obs_file: Path) -> None:
    pytest.importorskip("ray")
    here = tas("detect", str(obs_file), "--json")
    there = tas("detect", str(obs_file), "--json", "--ray", "local")
    assert there.returncode == 0, there.stderr
    a, b = json.loads(here.stdout), json.loads(there.stdout)  # one JSON document each
    assert [x["flagged"] for x in b["agents"]] == [x["flagged"] for x in a["agents"]]
    assert b["solve"]["status"] == "optimal"
