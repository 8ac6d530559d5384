"""The live page in a real headless browser against a real ``tas serve`` with its SUMO scenario.

Debian's ``chromium`` driven by playwright for Python (``executable_path``: playwright cannot
download its own browsers here). Without chromium or playwright the test is skipped, unless
``TAS_REQUIRE_BROWSER=1`` (set by ``.ci/run``), which makes that a failure. With
``TAS_SCREENSHOT=FILE.png`` the test also writes a screenshot of the page (the README's
``docs/figures/dashboard.png``).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

pytestmark = [pytest.mark.integration, pytest.mark.sumo]

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
# as the machine notes say: without the background-networking flags chromium keeps trying hosts
# this machine cannot reach
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
N_VEHICLES = int(os.environ.get("TAS_BROWSER_VEHICLES", "60"))
SCREENSHOT = os.environ.get("TAS_SCREENSHOT")


def _browser_or_skip() -> Any:
    why = None
    if not Path(CHROMIUM).exists():
        why = f"no chromium at {CHROMIUM} (apt-get install -y chromium)"
    else:
        try:
            from playwright.sync_api import sync_playwright
        except ImportError:
            why = "playwright is not installed (pip install playwright)"
    if why is not None:
        if os.environ.get("TAS_REQUIRE_BROWSER") == "1":
            pytest.fail(f"TAS_REQUIRE_BROWSER=1 but {why}")
        pytest.skip(why)
    return sync_playwright


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def service(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[tuple[str, subprocess.Popen[str]]]:
    _browser_or_skip()
    port = _free_port()
    work = tmp_path_factory.mktemp("serve")
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        TAS_SCENARIO__N_VEHICLES=str(N_VEHICLES),
        TAS_SCENARIO__SPEEDUP="20",
        TAS_SCENARIO__SEED="1",
        TAS_WINDOW__LENGTH_S="120",
    )
    cmd = [
        sys.executable,
        "-m",
        "tas.cli",
        "serve",
        "--port",
        str(port),
        "--no-persist",
        "--period",
        "2",
        "--log-level",
        "warning",
    ]
    log = (work / "serve.log").open("w")
    proc = subprocess.Popen(cmd, cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT, text=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if httpx.get(f"{url}/v1/reward", timeout=5.0).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            time.sleep(0.5)
        else:
            pytest.fail(f"tas serve gave no solve within 120 s: {(work / 'serve.log').read_text()}")
        yield url, proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()


def _page_state(page: Any) -> dict[str, Any]:
    return dict(
        page.evaluate(
            """() => ({
            solves: Number(document.body.dataset.solves),
            solvedAt: document.body.dataset.solvedAt || "",
            vehicles: [...document.querySelectorAll('[data-testid=vehicle]')]
                .map((e) => e.dataset.agentId),
            cells: [...document.querySelectorAll('[data-testid=heatmap-cell]')]
                .map((e) => e.dataset.state),
            flagged: [...document.querySelectorAll('[data-testid=flagged-item]')]
                .map((e) => e.dataset.agentId),
            bars: document.querySelectorAll('[data-testid=timeline-bar]').length,
            lanes: document.querySelectorAll('[data-testid=road-lanes] polyline').length,
            flaggedCount: document.querySelector('[data-testid=flagged-count]')?.innerText,
            threshold: document.querySelector('[data-testid=threshold-line]')
                ?.getAttribute('data-threshold'),
            solveCount: document.querySelector('[data-testid=solve-count]')?.innerText,
            connection: document.querySelector('[data-testid=connection]')?.innerText,
        })"""
        )
    )


def _same_solve(page: Any, url: str) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The page's state and the API's answers, all of one solve (retried across a new solve)."""
    for _ in range(10):
        before = httpx.get(f"{url}/v1/reward").json()
        anomalies = httpx.get(f"{url}/v1/anomalies").json()
        after = httpx.get(f"{url}/v1/reward").json()
        st = _page_state(page)
        if before["solved_at"] == after["solved_at"] == st["solvedAt"]:
            return st, before, anomalies
        time.sleep(0.3)  # a solve landed in between, or the page has not drawn it yet
    raise AssertionError("the page never showed the API's solve")


def test_the_live_page(service: tuple[str, subprocess.Popen[str]]) -> None:
    url, proc = service
    sync_playwright = _browser_or_skip()
    errors: list[str] = []
    t0 = time.monotonic()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1440, "height": 1000})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
            page.goto(url + "/")
            page.wait_for_function(
                "document.querySelectorAll('[data-testid=vehicle]').length > 0 && "
                "document.querySelectorAll('[data-testid=heatmap-cell]').length > 0",
                timeout=60_000,
            )
            # the road: the ring's 3 x 4 lanes, one dot per vehicle in the window
            page.wait_for_function(
                f"document.querySelectorAll('[data-testid=vehicle]').length == {N_VEHICLES}",
                timeout=30_000,
            )
            st, reward, anomalies = _same_solve(page, url)
            assert st["lanes"] == 12
            assert len(st["vehicles"]) == len(set(st["vehicles"])) == N_VEHICLES
            agents = httpx.get(f"{url}/v1/agents").json()["agents"]
            assert {a["agent_id"] for a in agents} <= set(st["vehicles"])
            # the heatmap: one cell per state, in the API's order
            assert st["cells"] == reward["states"]
            # the flagged list is /v1/anomalies, in its order
            assert st["flagged"] == [a["agent_id"] for a in anomalies["agents"]]
            # read in the same snapshot as the rest (a solve every 2 s would otherwise land
            # between two reads of the page)
            assert st["flaggedCount"] == str(len(anomalies["agents"]))
            assert float(st["threshold"] or "nan") == pytest.approx(anomalies["threshold"])
            # the page updates after the next solve, without a reload
            page.wait_for_function(
                f"Number(document.body.dataset.solves) > {st['solves']}", timeout=60_000
            )
            later = _page_state(page)
            assert later["bars"] > st["bars"] or later["bars"] == 60
            assert later["solveCount"] == str(later["solves"])
            assert later["connection"] == "live"
            if SCREENSHOT:
                _screenshot(page, Path(SCREENSHOT))
            assert errors == [], errors
            # tas serve stops promptly on SIGINT though this page holds an open event stream
            # (the stream ends on uvicorn's exit, not after its 60 s bound: measured 1-3 s)
            t_stop = time.monotonic()
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=60.0)
            assert proc.returncode in (0, -signal.SIGINT), proc.returncode
            assert time.monotonic() - t_stop < 30.0
        finally:
            browser.close()
    stop_s = time.monotonic() - t_stop
    print(f"browser test: {time.monotonic() - t0:.1f} s, SIGINT to exit {stop_s:.1f} s")


def _screenshot(page: Any, path: Path) -> None:
    """The README's figure: after a few solves, with flagged drivers listed when there are."""
    page.wait_for_function("Number(document.body.dataset.solves) >= 8", timeout=180_000)
    page.wait_for_timeout(1500)
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path), full_page=True)
