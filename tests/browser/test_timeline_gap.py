"""The live page after a quiet hour: its timeline marks the gap, with no failed solve.

External ingest only (no SUMO): traffic, a solve, an hour without traffic, traffic again and a
solve, watched in Debian's headless chromium (skipped without it, as ``test_dashboard.py``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from service_synth import fleet  # noqa: E402
from test_dashboard import CHROMIUM, FLAGS, _browser_or_skip  # noqa: E402

from service.api.app import create_app  # noqa: E402
from service.server import serve_in_thread  # noqa: E402
from service.settings import Settings  # noqa: E402

pytestmark = [pytest.mark.integration]


def _post_all(url: str, obs: list[object]) -> None:
    items = [o.to_dict() for o in obs]  # type: ignore[attr-defined]
    for k in range(0, len(items), 400):
        r = httpx.post(f"{url}/v1/observations", json={"observations": items[k : k + 400]})
        assert r.status_code == 202, r.text


def test_the_timeline_shows_a_gap_rather_than_a_failed_solve(rng: np.random.Generator) -> None:
    sync_playwright = _browser_or_skip()
    cfg = Settings(
        scenario={"enabled": False},
        solver={"period_s": 3600.0},
        window={"length_s": 60.0},
        persist=False,
    )
    before, _ = fleet(10, 2, 60, rng)
    after, _ = fleet(10, 2, 60, rng, t0=3660.0)
    errors: list[str] = []
    with serve_in_thread(create_app(cfg)) as url, sync_playwright() as p:
        _post_all(url, before)
        assert httpx.post(f"{url}/v1/solve", timeout=60).json()["status"] == "optimal"
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1440, "height": 1000})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
            page.goto(url + "/")
            page.wait_for_function("Number(document.body.dataset.solves) >= 1", timeout=60_000)
            _post_all(url, after)
            assert httpx.post(f"{url}/v1/solve", timeout=60).json()["status"] == "optimal"
            page.wait_for_function("Number(document.body.dataset.solves) >= 2", timeout=60_000)
            gaps = page.locator("[data-testid=timeline-gap]")
            assert gaps.count() == 1
            title = gaps.first.locator("title").text_content() or ""
            assert "no traffic from t = 59 s to 3660 s" in title, title
            assert page.locator("[data-testid=timeline-stale]").count() == 0
            fills = page.eval_on_selector_all(
                "[data-testid=timeline-bar]", "bars => bars.map((b) => b.getAttribute('fill'))"
            )
            assert len(fills) >= 2 and "#c0262d" not in fills, fills  # no failed solve
        finally:
            browser.close()
    assert not errors, errors
