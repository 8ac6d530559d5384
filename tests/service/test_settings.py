"""Settings from TAS_ environment variables: nesting, ranges, and nothing built at import."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import BaseModel, ValidationError

from service.settings import Settings
from sumo_scenarios.config import ANOMALY_PROFILES


def test_defaults_use_the_automatic_threshold() -> None:
    s = Settings()
    assert s.threshold.eps is None and s.threshold.contamination is None
    assert s.api_token is None and s.scenario.enabled


def test_nested_environment_variables(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TAS_WINDOW__LENGTH_S", "120")
    monkeypatch.setenv("TAS_SOLVER__PERIOD_S", "2.5")
    monkeypatch.setenv("TAS_SOLVER__LAM", "5")
    monkeypatch.setenv("TAS_THRESHOLD__EPS", "0.25")
    monkeypatch.setenv("TAS_SCENARIO__ENABLED", "false")
    monkeypatch.setenv("TAS_API_TOKEN", "s3cret")
    monkeypatch.setenv("TAS_MAX_BODY_BYTES", "4096")
    s = Settings()
    assert s.window.length_s == 120.0 and s.solver.period_s == 2.5 and s.solver.lam == 5.0
    assert s.threshold.eps == 0.25 and not s.scenario.enabled
    assert s.api_token is not None and s.api_token.get_secret_value() == "s3cret"
    assert "s3cret" not in repr(s)
    assert s.max_body_bytes == 4096


def test_every_anomaly_profile_is_a_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    for profile in ANOMALY_PROFILES:
        monkeypatch.setenv("TAS_SCENARIO__ANOMALY_PROFILE", profile)
        assert Settings().scenario.anomaly_profile == profile


@pytest.mark.parametrize(
    ("var", "value", "loc"),
    [
        ("TAS_WINDOW__LENGTH_S", "0", "window.length_s"),
        ("TAS_SOLVER__GAMMA", "1.0", "solver.gamma"),
        ("TAS_SOLVER__METHOD", "pdlp", "solver.method"),
        ("TAS_THRESHOLD__CONTAMINATION", "1.5", "threshold.contamination"),
        ("TAS_SCENARIO__ANOMALY_PROFILE", "reckless", "scenario.anomaly_profile"),
        ("TAS_MAX_BODY_BYTES", "10", "max_body_bytes"),
        ("TAS_WINDOW__MIN_SAMPLES", "1", "window.min_samples"),
        # the detector is the one default (detection.defaults): its switches are no settings
        ("TAS_SOLVER__SCORE", "distance", "solver.score"),
        ("TAS_SOLVER__DWELL_WEIGHT", "0", "solver.dwell_weight"),
    ],
)
def test_out_of_range_values_name_the_setting(
    monkeypatch: pytest.MonkeyPatch, var: str, value: str, loc: str
) -> None:
    monkeypatch.setenv(var, value)
    with pytest.raises(ValidationError) as err:
        Settings()
    assert loc in str(err.value).replace("\n", ".")


def test_eps_and_contamination_exclude_each_other(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TAS_THRESHOLD__EPS", "0.1")
    monkeypatch.setenv("TAS_THRESHOLD__CONTAMINATION", "0.1")
    with pytest.raises(ValidationError, match="at most one of eps and contamination"):
        Settings()


def test_empty_token_is_rejected(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TAS_API_TOKEN", "")
    with pytest.raises(ValidationError, match="api_token"):
        Settings()


def test_importing_the_service_reads_no_settings() -> None:
    env = dict(os.environ, TAS_WINDOW__LENGTH_S="-5")  # invalid: reading settings would raise
    code = "import service.app, service.cli, service.worker, service.feeder; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def _env_names(model: type[BaseModel], prefix: str) -> set[str]:
    out: set[str] = set()
    for name, f in model.model_fields.items():
        ann = f.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out |= _env_names(ann, f"{prefix}{name.upper()}__")
        else:
            out.add(f"{prefix}{name.upper()}")
    return out


def test_the_readme_lists_exactly_the_settings() -> None:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"^\| `(TAS_[A-Z_]+)` \|", readme, re.M))
    assert listed == _env_names(Settings, "TAS_")
