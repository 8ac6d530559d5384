"""`tas detect --plot` writes the figure; without matplotlib detect still works and --plot says
what is missing; `--json` agents carry their explanation."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from tas_synth import synth_lines

RUNNER = (
    "import argparse, sys\n"
    "from tas.detect import add_parsers\n"
    "p = argparse.ArgumentParser(prog='tas'); sub = p.add_subparsers(dest='command')\n"
    "add_parsers(sub); a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))\n"
)
# as if matplotlib were not installed: every import of it fails
NO_MATPLOTLIB = "import sys; sys.modules['matplotlib'] = None\n"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def tas(*argv: str, prelude: str = "") -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", prelude + RUNNER, *argv],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture
def obs_file(rng: np.random.Generator, write_jsonl: Callable[..., Path]) -> Path:
    return write_jsonl(synth_lines(rng, 12, 120, anomalous={2, 7}))


# the figure and the table are tested on flagged agents whatever the automatic threshold does
# with 12 synthetic agents: flag the two highest scores
FLAG_TWO = ("--contamination", str(2 / 12))


def _pct(x: float) -> str:
    return "under 1 %" if x < 0.005 else f"{100 * x:.0f} %"


def _red_pixels(img: Any) -> int:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.count_nonzero((r > 0.7) & (g < 0.3) & (b < 0.3)))


def test_plot_writes_a_png_with_the_flagged_agents_in_red(obs_file: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    import matplotlib.image

    png = tmp_path / "fig.png"
    r = tas("detect", str(obs_file), "--json", "--plot", str(png), *FLAG_TWO)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)  # --plot leaves stdout to the JSON
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    img = matplotlib.image.imread(png)
    assert img.shape[0] > 400 and img.shape[1] > 600
    assert float(np.std(img[..., :3])) > 0.05  # a drawing, not a blank canvas
    n_flagged = sum(a["flagged"] for a in d["agents"])
    assert n_flagged > 0 and _red_pixels(img) > 0  # the flagged bars are drawn in red
    quiet = tmp_path / "none.png"  # nobody over a threshold above every score: no red at all
    eps = str(max(a["distance"] for a in d["agents"]) + 1.0)
    assert tas("detect", str(obs_file), "--eps", eps, "--plot", str(quiet)).returncode == 0
    assert _red_pixels(matplotlib.image.imread(quiet)) == 0


def test_detect_runs_without_matplotlib_and_plot_names_it(obs_file: Path, tmp_path: Path) -> None:
    r = tas("detect", str(obs_file), "--json", prelude=NO_MATPLOTLIB)
    assert r.returncode == 0, r.stderr
    assert len(json.loads(r.stdout)["agents"]) == 12  # the explanations need no matplotlib
    png = tmp_path / "fig.png"
    r = tas("detect", str(obs_file), "--plot", str(png), prelude=NO_MATPLOTLIB)
    assert r.returncode == 2 and not png.exists()
    assert r.stderr.startswith("tas detect: error: --plot:") and "matplotlib" in r.stderr
    assert "traffic-anomaly-service[experiments]" in r.stderr and "Traceback" not in r.stderr
    assert r.stdout == ""  # it stopped before the solve: no table


def test_json_agents_carry_an_explanation_of_their_score(obs_file: Path) -> None:
    r = tas("detect", str(obs_file), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for a in d["agents"]:
        ex = a["explanation"]
        assert ex["score"] == pytest.approx(a["distance"], abs=1e-9)
        assert ex["summary"].startswith("Flagged" if a["flagged"] else "Drives like the majority")
        assert 1 <= len(ex["states"]) <= 3
        assert {st["state"] for st in ex["states"]} <= set(a["visited_states"])
        for st in ex["states"]:
            assert 0 < st["share"] <= 1 and 0 <= st["majority_share"] <= 1
            assert _pct(st["share"]) + " of its time" in st["text"]


def test_the_table_says_why_each_flagged_agent_is_flagged(obs_file: Path) -> None:
    d = json.loads(tas("detect", str(obs_file), "--json", *FLAG_TWO).stdout)
    r = tas("detect", str(obs_file), *FLAG_TWO)
    assert r.returncode == 0, r.stderr
    flagged = {a["agent_id"]: a["explanation"]["summary"] for a in d["agents"] if a["flagged"]}
    assert flagged
    why = [line.strip() for line in r.stdout.splitlines() if line.startswith("  ")]
    assert sorted(why) == sorted(f"{k}: {v}" for k, v in flagged.items())
    assert ("why (the numbers behind each: --json):" in r.stdout) == bool(flagged)
