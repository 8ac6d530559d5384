"""`tas import`: files, labels, a replay into a stand-in service, bad rows; `detect --format`."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest

from observations.record import observation_from_dict
from tas.cli import main as tas

HEADER = (
    "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,"
    "v_Length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID,Preceding,Following,Space_Headway,"
    "Time_Headway,Anomalous"
)


def _ngsim(path: Path, frames: int = 30, bad_line: int | None = None) -> Path:
    """Vehicle 2 follows vehicle 1 in Lane_ID 1 of 2, vehicle 3 drives alone in Lane_ID 2 and
    is labelled anomalous; rows vehicle by vehicle, frame by frame."""
    lines = [HEADER]
    for vid, lane, y0, lead, anomalous in (
        (1, 1, 300.0, 0, 0),
        (2, 1, 200.0, 1, 0),
        (3, 2, 250.0, 0, 1),
    ):
        for f in range(frames):
            y = y0 + 4.5 * f
            headway = 100.0 if lead else 0.0
            lines.append(
                f"{vid},{f + 1},{frames},0,{6 + 12 * (lane - 1)},{y},0,0,15,6,2,45,0,"
                f"{lane},{lead},0,{headway},0,{anomalous}"
            )
    if bad_line is not None:
        lines[bad_line - 1] = lines[bad_line - 1].replace(",45,", ",fast,", 1)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_import_writes_observations_and_labels(tmp_path: Path) -> None:
    out, labels = tmp_path / "obs.jsonl", tmp_path / "labels.json"
    src = _ngsim(tmp_path / "us101.csv")
    assert tas(["import", "ngsim", str(src), "-o", str(out), "--labels", str(labels)]) == 0
    obs = [observation_from_dict(json.loads(ln)) for ln in out.read_text().splitlines()]
    assert len(obs) == 90 and {o.agent_id for o in obs} == {"us101-1", "us101-2", "us101-3"}
    assert json.loads(labels.read_text()) == {"us101-1": False, "us101-2": False, "us101-3": True}
    follower = [o for o in obs if o.agent_id == "us101-2"]
    assert follower[0].gap == pytest.approx((100 - 15) * 0.3048) and follower[0].lane == 1


def test_a_bad_row_is_named_and_the_rows_before_it_are_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "obs.jsonl"
    src = _ngsim(tmp_path / "us101.csv", bad_line=45)  # vehicle 2's 14th row
    assert tas(["import", "ngsim", str(src), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "us101.csv:45: malformed row" in err
    kept = out.read_text().splitlines()
    assert f"the {len(kept)} observations before it are in {out}" in err
    assert len(kept) == 30 + 13  # vehicle 1's rows and vehicle 2's 13 rows before line 45


def test_a_missing_file_and_no_output_are_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert tas(["import", "fcd", str(tmp_path / "none.xml"), "-o", str(tmp_path / "o")]) == 2
    assert "none.xml" in capsys.readouterr().err
    assert tas(["import", "fcd", str(tmp_path / "none.xml")]) == 2
    assert "give -o FILE.jsonl" in capsys.readouterr().err


@pytest.fixture
def service() -> Iterator[dict[str, Any]]:
    """A stand-in for POST /v1/observations that wants a token."""
    state: dict[str, Any] = {"bodies": [], "sources": []}

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:  # noqa: N802 (http.server's name)
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            ok = self.headers.get("Authorization") == "Bearer tok"
            if ok:
                state["bodies"].append(body["observations"])
                state["sources"].append(body.get("source"))
            data = json.dumps({"accepted": len(body["observations"])} if ok else {}).encode()
            self.send_response(202 if ok else 401)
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


def test_post_replays_the_recording_in_time_order(
    tmp_path: Path, service: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    src = _ngsim(tmp_path / "us101.csv")
    argv = [
        "import",
        "ngsim",
        str(src),
        "--post",
        service["url"],
        "--token",
        "tok",
        "--pace",
        "100",
        "--batch-seconds",
        "1",
    ]
    assert tas(argv) == 0
    assert "90 observations" in capsys.readouterr().err
    bodies = service["bodies"]
    assert len(bodies) == 3  # 3 s of recording at 10 Hz, one batch a recorded second
    times = [o["t"] for b in bodies for o in b]
    assert times == sorted(times) and len(times) == 90
    (source,) = set(service["sources"])  # one producer, named for this run
    assert source.startswith("ngsim-")
    assert tas([*argv, "--source", "us101-a"]) == 0
    assert service["sources"][-1] == "us101-a"


def test_a_bad_source_is_refused_before_anything_is_read(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = _ngsim(tmp_path / "us101.csv")
    argv = ["import", "ngsim", str(src), "--post", "http://127.0.0.1:9", "--source", "a:b"]
    assert tas(argv) == 2
    assert "--source: must be 1-64 letters" in capsys.readouterr().err


def test_detect_reads_a_recording_and_names_its_bad_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = _ngsim(tmp_path / "us101.csv", bad_line=45)
    assert tas(["detect", str(src), "--format", "ngsim", "--json"]) == 2
    captured = capsys.readouterr()
    assert "us101.csv:45: malformed row" in captured.err and captured.out == ""
