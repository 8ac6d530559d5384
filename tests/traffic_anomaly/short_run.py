"""A short fixed-seed simulation, recorded with `tas simulate` as a user would."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SECONDS, SEED, VEHICLES = 60, 4, 40  # 2400 observations; `tas simulate` takes about 2 s


@dataclass(frozen=True)
class Run:
    path: Path  # the observations, .jsonl
    labels: dict[str, bool]

    def observations(self) -> list[dict[str, Any]]:
        with open(self.path, encoding="utf-8") as fh:
            return [json.loads(line) for line in fh]


def record(directory: Path) -> Run:
    """`tas simulate` of the short run into ``directory``."""
    obs, labels = directory / "obs.jsonl", directory / "labels.json"
    cmd = [sys.executable, "-m", "tas.cli", "simulate", "--seconds", str(SECONDS)]
    cmd += ["--seed", str(SEED), "--vehicles", str(VEHICLES), "--quiet"]
    cmd += ["--out", str(obs), "--labels", str(labels)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return Run(obs, json.loads(labels.read_text(encoding="utf-8")))
