"""`tas detect` / `tas fit-model`: the contract's JSON, clean errors, the model file."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from tas_synth import synth_lines

from detection.defaults import DEFAULT_PIPELINE
from detection.pipeline import ModelFileError, PipelineConfig, fit_model, load_model, save_model
from solver.discretize import Discretization

# Only the two commands of this package, so the test does not depend on the other subcommands.
RUNNER = (
    "import argparse, sys\n"
    "from tas.detect import add_parsers\n"
    "p = argparse.ArgumentParser(prog='tas'); sub = p.add_subparsers(dest='command')\n"
    "add_parsers(sub); a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))\n"
)


def tas(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", RUNNER, *argv], capture_output=True, text=True, timeout=120
    )


@pytest.fixture
def obs_file(rng: np.random.Generator, write_jsonl: Callable[..., Path]) -> Path:
    return write_jsonl(synth_lines(rng, 12, 60, anomalous={2, 7}))


def test_json_output_is_the_contract_object_and_nothing_else(obs_file: Path) -> None:
    r = tas("detect", str(obs_file), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)  # stdout holds exactly one JSON document
    labels = DEFAULT_PIPELINE.disc.state_labels()
    assert d["states"] == labels
    assert len(d["r0"]) == 24 and all(isinstance(x, float) for x in d["r0"])
    assert isinstance(d["threshold"], float) and d["metric"] == "chi2"  # the default
    assert {a["agent_id"] for a in d["agents"]} == {f"veh{i}" for i in range(12)}
    for a in d["agents"]:
        assert set(a) >= {"agent_id", "distance", "flagged", "visited_states", "reward"}
        assert a["distance"] >= 0 and isinstance(a["flagged"], bool)
        assert a["flagged"] == (a["distance"] > d["threshold"])
        assert set(a["reward"]) == set(a["visited_states"]) <= set(labels)
    assert set(d["solve"]) >= {"status", "seconds", "iterations", "warm_start", "method", "agents"}
    assert d["solve"]["status"] == "optimal" and d["solve"]["agents"] == 12


def test_paper_and_score_switch_the_measure(obs_file: Path) -> None:
    paper = json.loads(tas("detect", str(obs_file), "--json", "--paper").stdout)
    assert paper["metric"] == "linf_visited"
    dist = json.loads(tas("detect", str(obs_file), "--json", "--score", "distance").stdout)
    assert dist["metric"] == "linf_visited"
    # --score distance keeps the action costs and the other project defaults: another model
    assert [a["distance"] for a in dist["agents"]] != [a["distance"] for a in paper["agents"]]


def test_dwell_weight_switches_the_majority_dwelling_term(obs_file: Path) -> None:
    default = json.loads(tas("detect", str(obs_file), "--json").stdout)
    off = json.loads(tas("detect", str(obs_file), "--json", "--dwell-weight", "0").stdout)
    assert off["metric"] == default["metric"] == "chi2"
    assert off["r0"] != default["r0"]  # the term moves R_0's peaks
    bad = tas("detect", str(obs_file), "--dwell-weight", "-1")
    assert bad.returncode == 2 and "dwell_weight" in bad.stderr and "Traceback" not in bad.stderr


def test_eps_and_contamination_override_the_threshold(obs_file: Path) -> None:
    d = json.loads(tas("detect", str(obs_file), "--json", "--eps", "0.25").stdout)
    assert d["threshold"] == 0.25
    r = tas("detect", str(obs_file), "--json", "--contamination", "0.25")
    dist = sorted(a["distance"] for a in json.loads(r.stdout)["agents"])
    flagged = sum(a["flagged"] for a in json.loads(r.stdout)["agents"])
    assert flagged <= 3 and (flagged == 3 or dist[-3] == dist[-4])  # fewer only on a tie


def test_human_output_lists_agents(obs_file: Path) -> None:
    r = tas("detect", str(obs_file))
    assert r.returncode == 0, r.stderr
    assert "agents flagged" in r.stdout and "veh7" in r.stdout


def test_malformed_line_exits_non_zero_naming_line_and_field(
    write_jsonl: Callable[..., Path],
) -> None:
    good = {"agent_id": "a", "t": 0.0, "speed": 30.0, "lane": 0}
    p = write_jsonl([good, {**good, "t": 1.0}, {**good, "t": 2.0, "speed": "fast"}])
    r = tas("detect", str(p), "--json")
    assert r.returncode != 0 and r.stdout == ""
    assert f"{p}:3: speed: must be a number" in r.stderr
    assert "Traceback" not in r.stderr


def test_missing_file_exits_non_zero_without_traceback(tmp_path: Path) -> None:
    missing = str(tmp_path / "none.jsonl")
    for cmd in (["detect", missing], ["fit-model", missing, "-o", str(tmp_path / "m.json")]):
        r = tas(*cmd)
        assert r.returncode != 0
        assert "none.jsonl: no such file" in r.stderr and "Traceback" not in r.stderr


def test_fit_model_then_detect_with_model(
    obs_file: Path, rng: np.random.Generator, write_jsonl: Callable[..., Path], tmp_path: Path
) -> None:
    train = write_jsonl(synth_lines(rng, 20, 80, anomalous=set()), "train.jsonl")
    model = tmp_path / "model.json"
    r = tas("fit-model", str(train), "-o", str(model), "--gap-cuts", "40,90")
    assert r.returncode == 0, r.stderr
    m = json.loads(model.read_text())
    assert m["format"] == "tas-transition-model" and m["version"] == 1
    assert m["discretization"]["gap_cuts_m"] == [40.0, 90.0]
    assert np.asarray(m["counts"]).sum() == m["n_transitions"] == 20 * 79
    d = json.loads(tas("detect", str(obs_file), "--model", str(model), "--json").stdout)
    assert "dv-4..4|gap40..90" in d["states"]  # the default's states, cut by distance
    r = tas("detect", str(obs_file), "--model", str(model), "--gap-cuts", "50,100")
    assert r.returncode != 0 and "conflict" in r.stderr


def test_model_file_round_trip_and_validation(rng: np.random.Generator, tmp_path: Path) -> None:
    from detection.tracks import tracks_from_observations
    from observations.record import observation_from_dict

    obs = [observation_from_dict(r) for r in synth_lines(rng, 5, 30, anomalous={1})]
    cfg = PipelineConfig(prior="stay", alpha=0.5)
    model = fit_model(tracks_from_observations(obs), cfg)
    path = tmp_path / "m.json"
    save_model(model, path)
    back = load_model(path)
    np.testing.assert_array_equal(back.D, model.D)
    assert back.cfg.prior == "stay" and back.cfg.alpha == 0.5 and back.cfg.disc == cfg.disc
    P = back.P()
    assert P.shape == (6, 27, 27)
    np.testing.assert_allclose(P.sum(axis=2), 1.0)
    d = json.loads(path.read_text())
    d["counts"] = d["counts"][:-1]
    path.write_text(json.dumps(d))
    with pytest.raises(ModelFileError, match="counts: shape"):
        load_model(path)
    path.write_text(json.dumps({**d, "version": 99}))
    with pytest.raises(ModelFileError, match="version"):
        load_model(path)


def test_model_keeps_where_the_training_traffic_dwells(
    rng: np.random.Generator, tmp_path: Path
) -> None:
    from detection.pipeline import agent_counts
    from detection.tracks import tracks_from_observations
    from observations.record import observation_from_dict
    from solver.detector import majority_dwelling

    obs = [observation_from_dict(r) for r in synth_lines(rng, 8, 40, anomalous={3})]
    tracks = tracks_from_observations(obs)
    cfg = PipelineConfig()
    model = fit_model(tracks, cfg)
    assert model.dwelling is not None
    expected = majority_dwelling(agent_counts(tracks, cfg).Q.sum(axis=2).astype(float))
    np.testing.assert_allclose(model.dwelling, expected)
    path = tmp_path / "m.json"
    save_model(model, path)
    np.testing.assert_allclose(load_model(path).dwelling, model.dwelling)  # type: ignore[arg-type]
    d = json.loads(path.read_text())
    path.write_text(json.dumps({k: v for k, v in d.items() if k != "dwelling"}))
    assert load_model(path).dwelling is None  # a model written before the field still loads
    for bad, msg in (
        ([1.0, 2.0], "dwelling: shape"),
        ([-1.0] * 27, "dwelling: must be finite"),
        ("x", "dwelling: must be an array"),
    ):
        path.write_text(json.dumps({**d, "dwelling": bad}))
        with pytest.raises(ModelFileError, match=msg):
            load_model(path)


def test_the_default_chi2_runs_on_the_headway_states_and_explains_by_features(
    obs_file: Path,
) -> None:
    r = tas("detect", str(obs_file), "--json", "--score", "chi2")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d == json.loads(tas("detect", str(obs_file), "--json").stdout) | {"solve": d["solve"]}
    assert d["metric"] == "chi2" and d["states"] == DEFAULT_PIPELINE.disc.state_labels()
    regret = json.loads(tas("detect", str(obs_file), "--json", "--score", "regret").stdout)
    assert regret["metric"] == "regret" and regret["states"] == Discretization().state_labels()
    for a in d["agents"]:
        ex = a["explanation"]
        assert a["flagged"] == (a["distance"] > d["threshold"])
        assert sum(e["contribution"] for e in ex["shares"]) == pytest.approx(
            a["distance"], abs=1e-6
        )
