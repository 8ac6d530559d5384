"""A short ring recording by `tas simulate` in a child process, for the SUMO detection tests."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def simulate(
    tmp: Path, kind: str, vehicles: int, seconds: int, seed: int
) -> tuple[Path, dict[str, bool]]:
    """The observations file and the labels (agent_id -> anomalous) of a run with 20 % ``kind``
    drivers."""
    obs, labels = tmp / f"{kind}.jsonl", tmp / f"{kind}.labels.json"
    cmd = [sys.executable, "-m", "tas.cli", "simulate", "--seed", str(seed), "--quiet"]
    cmd += ["--seconds", str(seconds), "--vehicles", str(vehicles), "--anomaly-rate", "0.2"]
    cmd += ["--anomaly-profile", kind, "--out", str(obs), "--labels", str(labels)]
    subprocess.run(cmd, check=True, timeout=600)
    return obs, json.loads(labels.read_text())
