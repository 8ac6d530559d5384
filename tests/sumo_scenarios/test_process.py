"""The scenario child process: crashes are reported, the child never outlives its use."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from sumo_scenarios.config import ScenarioConfig
from sumo_scenarios.process import ScenarioCrashed, ScenarioProcess

pytestmark = pytest.mark.sumo

SHORT = ScenarioConfig(seconds=20.0, warmup_s=5.0, seed=2, n_vehicles=30)
LONG = ScenarioConfig(seconds=3600.0, warmup_s=5.0, seed=2, n_vehicles=30)
REPO = Path(__file__).resolve().parents[2]


def alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except (FileNotFoundError, ProcessLookupError):
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


def wait_gone(pid: int, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not alive(pid):
            return True
        time.sleep(0.05)
    return False


def test_normal_end_leaves_no_child() -> None:
    with ScenarioProcess(SHORT, batch_seconds=5.0) as proc:
        pid = proc.pid
        assert pid is not None
        n = sum(len(b) for b in proc)
        assert proc.finished and proc.stats().steps > 0
    assert n == 30 * 20
    assert wait_gone(pid)
    assert proc.get() is None  # finished stays finished


def test_close_mid_run_stops_the_child() -> None:
    proc = ScenarioProcess(LONG, batch_seconds=5.0)
    pid = proc.pid
    assert pid is not None
    assert proc.get(timeout=60.0)
    proc.close()
    proc.close()  # idempotent
    assert wait_gone(pid, timeout=1.0)
    with pytest.raises(ScenarioCrashed, match="closed"):
        proc.get()


def test_error_in_child_is_reported_with_its_cause() -> None:
    bad = ScenarioConfig(seconds=10.0, net_file="/nonexistent/ring.net.xml")
    with ScenarioProcess(bad) as proc:
        pid = proc.pid
        assert pid is not None
        with pytest.raises(ScenarioCrashed, match="network: .*nonexistent"):
            list(proc)
    assert wait_gone(pid)


def test_killed_child_is_reported() -> None:
    with ScenarioProcess(LONG, batch_seconds=5.0) as proc:
        assert proc.get(timeout=60.0)
        assert proc.pid is not None
        os.kill(proc.pid, signal.SIGKILL)
        with pytest.raises(ScenarioCrashed, match="signal 9"):
            while True:
                proc.get(timeout=30.0)
    assert not Path(proc.work_dir).exists()  # the killed child's files are gone too


def test_started_from_a_thread_that_ends() -> None:
    holder: list[ScenarioProcess] = []
    t = threading.Thread(target=lambda: holder.append(ScenarioProcess(SHORT, batch_seconds=5.0)))
    t.start()
    t.join()
    with holder[0] as proc:  # the starting thread is gone; the child must not be
        assert sum(len(b) for b in proc) == 30 * 20


def test_pace_holds_the_simulation_to_wall_time() -> None:
    # The child releases each batch on a wall-clock schedule from its own start (a batch late
    # under load lets the next ones catch up), so the robust check is the schedule's end: the
    # last batch never arrives before its simulated end / pace since the process started.
    # Unpaced, start-up and the 20 simulated seconds take about 1-1.5 s in all.
    arrivals = []
    start = time.monotonic()
    with ScenarioProcess(SHORT, batch_seconds=5.0, pace=5.0) as proc:  # 5 simulated s per s
        for batch in proc:
            arrivals.append((time.monotonic(), batch[-1].t))
    assert len(arrivals) == 4
    w_last, t_last = arrivals[-1]
    assert w_last - start >= (t_last + SHORT.sample_period_s) / 5.0 - 0.05  # 4 s


def test_timeout_when_no_batch_yet() -> None:
    with ScenarioProcess(LONG, batch_seconds=3000.0) as proc:
        with pytest.raises(TimeoutError):
            proc.get(timeout=0.5)


def _start_parent(code: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def test_child_dies_with_its_parent() -> None:
    parent = _start_parent(
        """
        import time
        from sumo_scenarios.config import ScenarioConfig
        from sumo_scenarios.process import ScenarioProcess
        if __name__ == "__main__":
            p = ScenarioProcess(ScenarioConfig(seconds=3600.0, warmup_s=5.0, n_vehicles=30))
            p.get(timeout=60.0)
            print(p.pid, flush=True)
            time.sleep(60)
        """
    )
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        assert alive(child)
        parent.kill()  # no cleanup code runs in the parent
        parent.wait(timeout=10)
        assert wait_gone(child, timeout=5.0)
    finally:
        parent.kill()
        parent.wait(timeout=10)
        if parent.stdout is not None:
            parent.stdout.close()


def test_ctrl_c_on_tas_simulate_stops_everything(tmp_path: Path) -> None:
    out = tmp_path / "o.jsonl"
    parent = _start_parent(
        f"""
        import sys
        from sumo_scenarios.cli import add_parser
        import argparse
        if __name__ == "__main__":
            p = argparse.ArgumentParser(); add_parser(p.add_subparsers())
            a = p.parse_args(["simulate", "--seconds", "3600", "--out", {str(out)!r}, "--quiet"])
            sys.exit(a.func(a))
        """
    )
    try:
        deadline = time.monotonic() + 60
        while not (out.exists() and out.stat().st_size > 0) and time.monotonic() < deadline:
            time.sleep(0.1)
        kids = children(parent.pid)
        assert kids, "the scenario child did not start"
        os.killpg(parent.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        assert parent.wait(timeout=20) == 130
        assert all(wait_gone(k, timeout=5.0) for k in kids)
    finally:
        parent.kill()
        parent.wait(timeout=10)
        if parent.stdout is not None:
            parent.stdout.close()
