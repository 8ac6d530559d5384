"""``detect(observations)``: the same default and the same flags as `tas detect` on the same data,
whatever form the data takes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from short_run import Run

from detection.defaults import DEFAULT_PIPELINE
from detection.pipeline import fit_model, save_model
from detection.tracks import read_tracks
from observations.record import observation_from_dict
from traffic_anomaly import DetectionResult, InputError, detect

ROOT = Path(__file__).resolve().parents[2]


def _tas_detect(path: Path, *options: str) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "tas.cli", "detect", str(path), "--json", *options]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    result: dict[str, Any] = json.loads(out.stdout)
    return result


@pytest.fixture(scope="module")
def frame(short_run: Run) -> pd.DataFrame:
    return pd.read_json(short_run.path, lines=True)


@pytest.fixture(scope="module")
def on_frame(frame: pd.DataFrame) -> DetectionResult:
    return detect(frame)


@pytest.mark.sumo
def test_detect_on_a_dataframe_flags_the_drivers_tas_detect_flags(
    short_run: Run, on_frame: DetectionResult
) -> None:
    cli = _tas_detect(short_run.path)
    flagged = sorted(a["agent_id"] for a in cli["agents"] if a["flagged"])
    assert 0 < len(flagged) < len(cli["agents"])  # the seed has both kinds
    assert sorted(on_frame.flagged) == flagged
    mine = on_frame.to_dict()
    assert set(mine) == set(cli)
    # the whole result object but the solve's timing: threshold, R_0, every agent's score,
    # rewards and explanation
    assert {k: v for k, v in mine.items() if k != "solve"} == {
        k: v for k, v in cli.items() if k != "solve"
    }
    assert mine["solve"]["status"] == cli["solve"]["status"] == "optimal"


@pytest.mark.sumo
def test_a_path_and_an_iterable_give_the_frames_result(
    short_run: Run, on_frame: DetectionResult
) -> None:
    dicts = short_run.observations()
    for other in (detect(short_run.path), detect(str(short_run.path)), detect(iter(dicts))):
        assert other.agent_ids == on_frame.agent_ids
        assert other.scores.tolist() == pytest.approx(on_frame.scores.tolist(), abs=1e-9)
        assert other.flagged == on_frame.flagged
    observations = [observation_from_dict(d) for d in dicts]
    assert detect(observations).flagged == on_frame.flagged


@pytest.mark.sumo
def test_the_frame_the_explanations_and_r0(on_frame: DetectionResult) -> None:
    df = on_frame.to_frame()
    assert df.index.name == "agent_id" and list(df.index) == on_frame.agent_ids
    assert list(df.columns) == ["score", "flagged", "transitions", "visited_states", "summary"]
    assert df["flagged"].tolist() == (df["score"] > on_frame.threshold).tolist()
    assert sorted(df.index[df["flagged"]]) == sorted(on_frame.flagged)
    assert df["score"].tolist() == on_frame.scores.tolist()
    assert (df["transitions"] > 0).all() and (df["visited_states"] > 0).all()
    top = on_frame.flagged[0]  # largest score first
    assert on_frame.scores[on_frame.agent_ids.index(top)] == df["score"].max()
    why = on_frame.explanation(top)
    assert why["summary"].startswith("Flagged") and df.loc[top, "summary"] == why["summary"]
    with pytest.raises(KeyError, match="nobody"):
        on_frame.explanation("nobody")
    assert list(on_frame.r0) == on_frame.states == on_frame.to_dict()["states"]
    assert list(on_frame.r0.values()) == pytest.approx(on_frame.to_dict()["r0"], abs=1e-9)
    assert str(on_frame).splitlines()[0].split() == ["agent_id", "distance", "visited", "flagged"]


@pytest.mark.sumo
def test_labels_score_the_flags(short_run: Run, frame: pd.DataFrame) -> None:
    r = detect(frame, labels=short_run.labels, eps=0.0)  # every driver with a positive score
    positive = [a for a, s in zip(r.agent_ids, r.scores, strict=True) if s > 0]
    assert sorted(r.flagged) == sorted(positive)
    scores = r.to_dict()["labels"]
    assert scores["labelled"] == len(short_run.labels)
    assert scores["true_positives"] + scores["false_negatives"] == sum(short_run.labels.values())
    df = r.to_frame()
    assert df["anomalous"].tolist() == [short_run.labels[a] for a in r.agent_ids]
    assert str(r).splitlines()[-1].startswith(f"against {len(short_run.labels)} labelled agents")


@pytest.mark.sumo
def test_a_model_file_gives_the_default_pipelines_result(
    short_run: Run, on_frame: DetectionResult, tmp_path: Path
) -> None:
    model = fit_model(read_tracks(short_run.path), DEFAULT_PIPELINE)
    save_model(model, tmp_path / "model.json")
    for m in (tmp_path / "model.json", model):
        r = detect(short_run.path, model=m)
        assert r.flagged == on_frame.flagged
        assert r.scores.tolist() == pytest.approx(on_frame.scores.tolist(), abs=1e-9)


def _rows(n: int = 4) -> list[dict[str, Any]]:
    one = {"speed": 30.0, "accel": 0.0, "lane": 1}
    lead = {"leader_id": "b", "leader_speed": 29.0, "gap": 40.0}
    return [{"agent_id": "a", "t": float(k), **one, **lead} for k in range(n)]


def test_a_bad_row_is_named_with_its_field() -> None:
    rows = _rows()
    rows[2]["gap"] = -1.0
    df = pd.DataFrame(rows, index=["w", "x", "y", "z"])
    with pytest.raises(InputError, match=r"^row 2 \(index 'y'\): gap: must be a number in"):
        detect(df)
    with pytest.raises(InputError, match=r"^item 2: gap: must be a number in"):
        detect(rows)
    rows = _rows()
    rows[3]["t"] = 1.0
    with pytest.raises(InputError, match=r"^row 3 \(index 3\): t: not after the previous sample"):
        detect(pd.DataFrame(rows))
    with pytest.raises(InputError, match=r"^columns: label: not an observation field"):
        detect(pd.DataFrame(_rows()).assign(label=True))
    with pytest.raises(TypeError, match="expected a path, a pandas DataFrame or an iterable"):
        detect(_rows()[0])
    with pytest.raises(ValueError, match="format and import_options apply to a path"):
        detect(_rows(), format="highd")


def test_empty_cells_are_nulls_and_numeric_ids_strings() -> None:
    rows = _rows(2)
    rows[1].update(leader_id=None, leader_speed=None, gap=None, accel=None)
    df = pd.DataFrame(rows)
    df["agent_id"] = [7, 7]  # pandas reads numeric-looking ids as numbers
    from traffic_anomaly.inputs import read_input

    (track,) = read_input(df)
    assert track.agent_id == "7" and len(track) == 2
    assert track.gap_m[0] == 40.0 and pd.isna(track.gap_m[1]) and pd.isna(track.accel_mps2[1])


def test_the_package_loads_neither_pandas_nor_the_detector_until_used() -> None:
    code = (
        "import sys\n"
        "import traffic_anomaly.client, traffic_anomaly.local\n"
        "from traffic_anomaly import Client, LocalService, InvalidRequest\n"
        "heavy = {'numpy', 'pandas', 'detection', 'solver', 'highspy'} & set(sys.modules)\n"
        "assert not heavy, heavy\n"
        "from traffic_anomaly import detect\n"
        "assert 'pandas' not in sys.modules\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
