"""End to end in headless Chromium: open the dashboard, start a run, watch the plots change.

Saves ``artifacts/dashboard.png``; with ``TRACT_REFRESH_SCREENSHOT=1`` it also replaces the README's
screenshot ``docs/img/dashboard.png``, so that an ordinary test run leaves the checkout clean.
The run uses the shipped TRACT checkpoint when one exists, else the stand-in policy on the real
control loop (conftest), so the screenshot shows whichever is real in this checkout.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest
from chromium import chromium_context, needs_chromium
from standin_loop import make_stack, stand_in_factory

from app.loops import Catalog, control_loop_factory
from app.session import Speed

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [
    pytest.mark.browser,
    needs_chromium,
]

PLOTS = """() => {
  const reg = (window.__viserTestpoints || {}).uplots || {};
  return Object.values(reg).map((p) => [p.chart.series[0].label, p.chart.scales.x.max]);
}"""


def _last_times(frame) -> dict[str, float]:
    """Right end of the drawn x range of each time plot (label "t [s]"), by plot order."""
    return {f"{i}": x for i, (label, x) in enumerate(frame.evaluate(PLOTS)) if label == "t [s]"}


def test_dashboard_runs_and_plots_change(tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api")
    catalog = Catalog()
    shipped = any(catalog.arch(p) == "tract" for p in catalog.checkpoints().values())
    stack = make_stack(tmp_path, control_loop_factory(catalog) if shipped else None)
    try:
        with sync_api.sync_playwright() as pw, chromium_context(pw) as (browser, guard):
            page = browser.new_page()
            page.goto(stack.url)
            page.wait_for_function("document.getElementById('viser').src.length > 0")
            frame = page.frame_locator("#viser")
            frame.locator("canvas").first.wait_for(timeout=60_000)
            viser = next(
                f for f in page.frames if f.url.startswith(f"http://127.0.0.1:{stack.config.viser_port}")
            )
            page.click("#start")
            page.wait_for_function(
                "document.getElementById('status').dataset.state === 'running'", timeout=60_000
            )
            viser.wait_for_function(f"({PLOTS})().length >= 4", timeout=60_000)
            # Two successive readings whose time axes all advanced: the plots are live. (The very
            # first reading can be uPlot's default scale, before any data.) A loaded CI box may
            # deliver updates slowly, hence polling rather than one fixed sleep.
            deadline = time.monotonic() + 30.0
            first = _last_times(viser)
            assert len(first) == 3  # phase, integrator, wipe over time (γ is over the horizon j)
            while True:
                time.sleep(0.5)
                second = _last_times(viser)
                if all(second[k] > first[k] for k in first):
                    break
                assert time.monotonic() < deadline, (first, second)
                first = second
            viser.add_style_tag(content=".mantine-Notification-root { display: none; }")  # "software WebGL"
            assert page.locator("#status").get_attribute("data-state") == "running", page.inner_text(
                "#status"
            )
            assert page.locator("#error").is_hidden()
            # to the end of the run at full speed: the README's screenshot shows a finished run
            # with its verdict (the shipped T_F on the default seed 0 succeeds)
            stack.session.set_speed(Speed.MAX)
            page.wait_for_function("document.getElementById('verdict').dataset.success", timeout=600_000)
            assert page.locator("#verdict").is_visible()
            if shipped:
                assert page.locator("#verdict").get_attribute("data-success") == "true", page.inner_text(
                    "#verdict"
                )
            shot = ROOT / "artifacts" / "dashboard.png"
            shot.parent.mkdir(exist_ok=True)
            page.screenshot(path=str(shot))
            if os.environ.get("TRACT_REFRESH_SCREENSHOT") == "1":
                shutil.copyfile(shot, ROOT / "docs" / "img" / "dashboard.png")
            guard.check()
    finally:
        stack.close()


def test_a_newcomer_sees_the_run_from_its_start_to_its_verdict(tmp_path):
    """The autostarted run waits for the first page, ends with the evaluation's verdict in the
    status, the recordings list keeps its elements, /docs renders offline, and nothing on any
    page logs an error or asks a host that is not loopback."""
    sync_api = pytest.importorskip("playwright.sync_api")
    ticks = 90  # 3 s episodes: the circle never seats the tool
    stack = make_stack(tmp_path, stand_in_factory(time_limit=ticks))
    stack.autostart()
    try:
        time.sleep(1.0)
        assert stack.session.status.state == "idle"  # nobody is watching yet
        with sync_api.sync_playwright() as pw, chromium_context(pw) as (browser, guard):
            page = browser.new_page()
            page.goto(stack.url)
            page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=120_000)
            page.wait_for_function(
                "document.getElementById('verdict').dataset.success === 'false'", timeout=120_000
            )
            verdict = page.inner_text("#verdict")
            assert "failure" in verdict and "time limit" in verdict and "in its holder" in verdict, verdict
            assert "P0" in verdict and "%" in verdict, verdict
            api = stack.session.status.verdict
            assert api is not None and api.end_reason == "time_limit" and api.ticks == ticks
            assert "ended" in page.inner_text("#status")

            row = page.locator("#recording-list li").first
            row.wait_for(timeout=30_000)
            button = row.locator("button").element_handle()
            page.wait_for_timeout(11_000)  # two refreshes of the list
            assert button.evaluate("b => b.isConnected"), "the rerun button was replaced by a refresh"

            page.click("#reset")  # a new run: the verdict of the last one goes
            page.wait_for_function("document.getElementById('verdict').hidden", timeout=30_000)

            docs = browser.new_page()
            docs.goto(f"{stack.url}/docs")
            docs.wait_for_selector(".swagger-ui .info .title", timeout=60_000)
            assert "tract dashboard" in docs.inner_text(".swagger-ui .info .title")
            docs.wait_for_selector("#operations-session-start_api_session_start_post", timeout=30_000)
            guard.check()
    finally:
        stack.close()
