"""``tas simulate``: files, posting to a real local HTTP endpoint, argument errors."""

from __future__ import annotations

import argparse
import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest

from observations.record import observation_from_dict
from sumo_scenarios.cli import add_parser


def tas_simulate(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="tas")
    add_parser(parser.add_subparsers())
    args = parser.parse_args(["simulate", *argv])
    code: int = args.func(args)
    return code


@pytest.fixture
def service() -> Iterator[dict[str, Any]]:
    """A stand-in for POST /v1/observations that wants a token and fails its first request."""
    state: dict[str, Any] = {"bodies": [], "sources": [], "auth": [], "calls": 0}

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:  # noqa: N802 (http.server's name)
            state["calls"] += 1
            body = self.rfile.read(int(self.headers["Content-Length"]))
            state["auth"].append(self.headers.get("Authorization"))
            if state["calls"] == 1:
                code, answer = 503, {"detail": "warming up"}
            elif self.path != "/v1/observations":
                code, answer = 404, {"detail": "not found"}
            elif self.headers.get("Authorization") != "Bearer tok":
                code, answer = 401, {"detail": "bad token"}
            else:
                items = json.loads(body)["observations"]
                state["bodies"].append(items)
                state["sources"].append(json.loads(body).get("source"))
                code, answer = 202, {"accepted": len(items)}
            data = json.dumps(answer).encode()
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, format: str, *args: Any) -> None:  # quiet
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    state["url"] = f"http://127.0.0.1:{server.server_address[1]}"
    yield state
    server.shutdown()
    server.server_close()


@pytest.mark.sumo
def test_out_labels_and_post(
    tmp_path: Path, service: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    out, labels = tmp_path / "obs.jsonl", tmp_path / "labels.json"
    code = tas_simulate(
        "--seconds",
        "30",
        "--warmup",
        "10",
        "--vehicles",
        "30",
        "--seed",
        "4",
        "--anomaly-rate",
        "0.2",
        "--out",
        str(out),
        "--labels",
        str(labels),
        "--post",
        service["url"],
        "--token",
        "tok",
        "--batch-seconds",
        "10",
    )
    assert code == 0
    lines = out.read_text().splitlines()
    assert len(lines) == 30 * 30
    for line in lines:
        o = observation_from_dict(json.loads(line))
        assert o.x is not None and o.y is not None and o.pos is not None  # for the live page
    posted = [o for body in service["bodies"] for o in body]
    assert posted == [json.loads(line) for line in lines]
    assert [len(b) for b in service["bodies"]] == [300, 300, 300]
    lab = json.loads(labels.read_text())
    assert len(lab) == 30 and sum(lab.values()) == 6
    err = capsys.readouterr().err
    assert "real time" in err and "900 accepted" in err
    (source,) = set(service["sources"])  # one producer, named for this run
    assert source.startswith("sim-") and f"from source {source}" in err


def test_a_bad_source_is_an_error_naming_the_option(capsys: pytest.CaptureFixture[str]) -> None:
    assert tas_simulate("--post", "http://127.0.0.1:9", "--source", "two words") == 2
    assert "--source: must be 1-64 letters" in capsys.readouterr().err


@pytest.mark.sumo
def test_wrong_token_fails_with_the_status(
    tmp_path: Path, service: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    code = tas_simulate(
        "--seconds",
        "10",
        "--warmup",
        "0",
        "--vehicles",
        "15",
        "--post",
        service["url"],
        "--token",
        "wrong",
        "--quiet",
    )
    assert code == 1
    assert "HTTP 401" in capsys.readouterr().err


@pytest.mark.sumo
def test_erratic_profile_is_a_choice(tmp_path: Path) -> None:
    out, labels = tmp_path / "obs.jsonl", tmp_path / "labels.json"
    assert (
        tas_simulate(
            "--anomaly-profile",
            "erratic",
            "--seconds",
            "10",
            "--warmup",
            "5",
            "--vehicles",
            "30",
            "--out",
            str(out),
            "--labels",
            str(labels),
            "--quiet",
        )
        == 0
    )
    assert sum(json.loads(labels.read_text()).values()) == 6  # default rate 0.2
    assert len(out.read_text().splitlines()) == 30 * 10


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--anomaly-rate", "1.5", "--out", "-"], "anomaly_rate"),
        (["--seconds", "-1", "--out", "-"], "seconds"),
        (["--sample-period", "0.3", "--out", "-"], "sample_period_s"),
        ([], "--out"),
    ],
)
def test_bad_arguments_exit_2_naming_them(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert tas_simulate(*argv) == 2
    assert needle in capsys.readouterr().err
