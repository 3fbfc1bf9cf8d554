"""End to end in headless Chromium: open the dashboard, start a run, watch the plots change.

Saves ``artifacts/dashboard.png`` (the README's screenshot, copied to ``docs/img/dashboard.png``).
The run uses the shipped TRACT checkpoint when one exists, else the stand-in policy on the real
control loop (conftest), so the screenshot shows whichever is real in this checkout.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import pytest
from chromium import CHROMIUM, FLAGS, needs_chromium
from standin_loop import make_stack

from app.loops import Catalog, control_loop_factory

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
    profile = tempfile.mkdtemp(prefix="tract-chromium-")
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch_persistent_context(
                profile,
                executable_path=str(CHROMIUM),
                args=FLAGS,
                headless=True,
                viewport={"width": 1280, "height": 1000},
            )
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
            shot = ROOT / "artifacts" / "dashboard.png"
            shot.parent.mkdir(exist_ok=True)
            page.screenshot(path=str(shot))
            (ROOT / "docs" / "img").mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, ROOT / "docs" / "img" / "dashboard.png")
            browser.close()
    finally:
        stack.close()
        shutil.rmtree(profile, ignore_errors=True)
