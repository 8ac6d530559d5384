"""Settings from TAS_ environment variables: nesting, ranges, and nothing built at import."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import BaseModel, ValidationError

from service.settings import Settings, describe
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
    with pytest.raises(ValidationError, match="TAS_API_TOKEN"):
        Settings()


def test_importing_the_service_reads_no_settings() -> None:
    env = dict(os.environ, TAS_WINDOW__LENGTH_S="-5")  # invalid: reading settings would raise
    code = (
        "import service.api.app, service.cli, service.solving.worker, service.ingest.feeder; "
        "print('ok')"
    )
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


# ---- every row of the README's table: its range is what the service (and its consumers) accept

README = Path(__file__).resolve().parents[2] / "README.md"
# | `TAS_X` | default | range (may hold escaped pipes: a \| b) | meaning |
_ROW = re.compile(r"^\| `(TAS_[A-Z_]+)` \| ([^|]*) \| ((?:\\\||[^|])*) \|", re.M)
_INTERVAL = re.compile(r"^([\[(])(\S+), (\S+)([\])])$")
# rows whose range is no interval or list of choices: a value each that the service refuses
_SPECIAL = {
    "TAS_API_TOKEN": "",  # empty: refused (unset it to disable authentication)
    "TAS_SOLVER__DWELLING_MODEL": "/nonexistent/model.json",
    "TAS_DATA_DIR": "/proc/version/data",  # below a regular file: cannot hold the database
    "TAS_SCENARIO__SUMOCFG": "/nonexistent/scenario.sumocfg",
    "TAS_SCENARIO__ANOMALOUS_VTYPE": "aggr*",  # without TAS_SCENARIO__SUMOCFG: refused
}


def _rows() -> list[tuple[str, str, str]]:
    return [(v, d.strip(), r.strip()) for v, d, r in _ROW.findall(README.read_text("utf-8"))]


def _number(x: float) -> str:
    return str(int(x)) if x.is_integer() else repr(x)


def _outside(var: str, default: str, rng: str) -> str:
    """A value just outside the row's range (above it when bounded above)."""
    if var in _SPECIAL:
        return _SPECIAL[var]
    m = _INTERVAL.match(rng)
    if m:
        lo_bracket, lo, hi, hi_bracket = m.groups()
        if hi != "inf":
            x = float(hi)
            return (
                _number(x) if hi_bracket == ")" else _number(x + 1 if x.is_integer() else x * 1.01)
            )
        x = float(lo)
        return _number(x) if lo_bracket == "(" else _number(x - 1)
    if "\\|" in rng:
        return "no-such-choice"
    if default in ("true", "false"):
        return "maybe"
    raise AssertionError(f"{var}: no out-of-range value for the range {rng!r}; add one to _SPECIAL")


@pytest.fixture(scope="module")
def serve_exits(
    tmp_path_factory: pytest.TempPathFactory,
) -> dict[str, subprocess.CompletedProcess[str]]:
    """`tas serve` with each row's out-of-range value, four at a time (each exits before
    uvicorn starts, about a second)."""
    from concurrent.futures import ThreadPoolExecutor

    cwd = tmp_path_factory.mktemp("serve")  # nothing may be written, and nothing here
    base = {k: v for k, v in os.environ.items() if not k.startswith("TAS_")}
    cmd = [sys.executable, "-m", "tas.cli", "serve", "--port", "0"]

    def run(row: tuple[str, str, str]) -> tuple[str, subprocess.CompletedProcess[str]]:
        env = {**base, row[0]: _outside(*row)}
        return row[0], subprocess.run(
            cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=120
        )

    with ThreadPoolExecutor(max_workers=4) as pool:
        return dict(pool.map(run, _rows()))


@pytest.mark.parametrize("row", _rows(), ids=lambda row: row[0])
def test_tas_serve_refuses_every_setting_out_of_range(
    row: tuple[str, str, str], serve_exits: dict[str, subprocess.CompletedProcess[str]]
) -> None:
    out = serve_exits[row[0]]
    assert out.returncode == 2, (_outside(*row), out.stdout, out.stderr)
    assert row[0] in out.stderr, out.stderr  # the message names the setting
    assert "Traceback" not in out.stderr and "Uvicorn running" not in out.stderr + out.stdout


def _interval_rows() -> list[tuple[str, str, str]]:
    return [r for r in _rows() if _INTERVAL.match(r[2]) and r[0] not in _SPECIAL]


@pytest.mark.parametrize("row", _interval_rows(), ids=lambda row: row[0])
def test_each_range_bound_is_what_the_settings_and_their_consumers_accept(
    row: tuple[str, str, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Closed bounds pass, open ones fail, values just inside open ones pass: the README's
    range is exactly what Settings() (the Field bounds and the consumers' own checks) accepts."""
    var, _, rng = row
    m = _INTERVAL.match(rng)
    assert m is not None
    lo_bracket, lo, hi, hi_bracket = m.groups()

    def accepted(value: str) -> bool:
        monkeypatch.setenv(var, value)
        try:
            Settings()
        except ValidationError as e:
            assert var in describe(e)[0]
            return False
        return True

    lo_x = float(lo)
    assert accepted(_number(lo_x)) is (lo_bracket == "["), lo
    if lo_bracket == "(":
        assert accepted(repr(lo_x + 1e-9))
    if hi == "inf":
        assert accepted("1e300") and not accepted("inf")
    else:
        hi_x = float(hi)
        assert accepted(_number(hi_x)) is (hi_bracket == "]"), hi
        if hi_bracket == ")":
            assert accepted(repr(hi_x - 1e-9))


def test_the_settings_check_is_the_consumers_own(monkeypatch: pytest.MonkeyPatch) -> None:
    """A stricter solver or scenario check is the settings check at once (no second copy of
    their bounds to drift): each refusal names the setting."""
    import solver
    import solver.thresholds
    import sumo_scenarios.config
    import sumo_scenarios.process

    def strict_contamination(scores: object, c: float) -> float:
        if c > 0.3:
            raise ValueError(f"contamination: must lie in [0, 0.3], got {c}")
        return 0.0

    monkeypatch.setattr(solver.thresholds, "threshold_contamination", strict_contamination)
    with pytest.raises(
        ValidationError, match=r"TAS_THRESHOLD__CONTAMINATION: contamination: .*0\.3"
    ):
        Settings(threshold={"contamination": 0.4})
    assert Settings(threshold={"contamination": 0.3}).threshold.contamination == 0.3

    check = solver.JointIRLDetector._check_params

    def strict_gamma(self: solver.JointIRLDetector) -> None:
        if self.gamma > 0.95:
            raise ValueError(f"gamma: must lie in (0, 0.95], got {self.gamma}")
        check(self)

    monkeypatch.setattr(solver.JointIRLDetector, "_check_params", strict_gamma)
    with pytest.raises(ValidationError, match="TAS_SOLVER__GAMMA: gamma: must lie in"):
        Settings(solver={"gamma": 0.96})

    def strict_stream(batch_seconds: float, pace: float | None) -> None:
        if pace is not None and pace > 100:
            raise ValueError(f"pace must be None or in (0, 100], got {pace}")

    monkeypatch.setattr(sumo_scenarios.process, "check_stream", strict_stream)
    with pytest.raises(ValidationError, match="TAS_SCENARIO__SPEEDUP: pace must"):
        Settings(scenario={"speedup": 200.0})

    class StrictConfig(sumo_scenarios.config.ScenarioConfig):
        def __post_init__(self) -> None:
            super().__post_init__()
            if self.n_vehicles > 500:
                raise ValueError(f"ScenarioConfig.n_vehicles must be <= 500, got {self.n_vehicles}")

    monkeypatch.setattr(sumo_scenarios.config, "ScenarioConfig", StrictConfig)
    with pytest.raises(ValidationError, match="TAS_SCENARIO__N_VEHICLES: ScenarioConfig"):
        Settings(scenario={"n_vehicles": 600})


def test_a_sumocfg_scenario_is_read_at_start_and_named_when_missing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sumo_scenarios.sumocfg import SumocfgConfig

    missing = tmp_path / "gone.sumocfg"
    monkeypatch.setenv("TAS_SCENARIO__SUMOCFG", str(missing))
    with pytest.raises(ValidationError) as err:
        Settings()
    (line,) = describe(err.value)
    assert line.startswith("TAS_SCENARIO__SUMOCFG: ") and str(missing) in line
    monkeypatch.setenv("TAS_SCENARIO__ENABLED", "false")  # a disabled scenario reads no file
    assert Settings().scenario.sumocfg == missing
    (tmp_path / "n.net.xml").write_text("<net/>")
    cfg = tmp_path / "a.sumocfg"
    cfg.write_text('<configuration><net-file value="n.net.xml"/></configuration>')
    monkeypatch.setenv("TAS_SCENARIO__ENABLED", "true")
    monkeypatch.setenv("TAS_SCENARIO__SUMOCFG", str(cfg))
    monkeypatch.setenv("TAS_SCENARIO__ANOMALOUS_VTYPE", "aggr*")
    run = Settings().scenario.config(run=2)
    assert run == SumocfgConfig(sumocfg=str(cfg), seconds=3600.0, seed=2, anomalous_vtype="aggr*")
    assert run.net_file == str(tmp_path / "n.net.xml")


def test_the_window_scores_agents_as_tas_detect_does() -> None:
    """The service's default pipeline is tas detect's on the window's states: the same rule of
    who is scored (min_samples 2: one transition), the same prior and state filter."""
    from dataclasses import replace

    from detection.defaults import DEFAULT_PIPELINE

    w = Settings().window
    assert w.pipeline() == replace(DEFAULT_PIPELINE, disc=w.discretization())
    assert Settings(window={"min_samples": 12}).window.pipeline().min_transitions == 11
