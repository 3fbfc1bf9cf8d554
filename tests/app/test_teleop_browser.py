"""Headless Chromium drives the teleop panel: "Teleop mode", then a held "+z" button lifts the robot."""

from __future__ import annotations

import time

import pytest
from chromium import CHROMIUM, FLAGS, needs_chromium
from test_teleop_app import rig, wait_for  # noqa: F401  (rig: the stack with teleop mounted)

LONG = 120_000  # [ms] software WebGL on a busy 2-core machine renders a frame in ~0.1-1 s

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,  # ~1 min: `pytest -m browser tests/app/test_teleop_browser.py`
    needs_chromium,
]


def test_holding_a_button_in_the_browser_moves_the_robot(rig, tmp_path):  # noqa: F811
    sync_api = pytest.importorskip("playwright.sync_api")
    teleop = rig.teleop
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch_persistent_context(
            str(tmp_path / "profile"),
            executable_path=str(CHROMIUM),
            args=FLAGS,
            viewport={"width": 1100, "height": 800},
        )
        try:
            page = browser.new_page()
            page.goto(f"http://127.0.0.1:{rig.viser_port}", timeout=LONG)
            page.get_by_role("tab", name="Teleop").click(timeout=LONG)
            page.get_by_role("button", name="Teleop mode").click(timeout=LONG)
            wait_for(lambda: teleop.active and teleop.loop.status().tick > 5)
            env = teleop.loop.env
            z0 = float(env.data.site_xpos[env.ids.tcp_site, 2])
            start = teleop.loop.status().target[2]
            # force: skip the "stable element" wait, which a busy software-WebGL page can miss for long
            page.get_by_role("combobox", name="step").click(force=True, timeout=LONG)
            page.get_by_role("option", name="20 mm").click(force=True, timeout=LONG)
            wait_for(lambda: rig.panel.step.value == "20 mm")
            up = page.get_by_role("button", name="+z", exact=True)
            box = up.bounding_box(timeout=LONG)
            page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
            page.mouse.down()  # the first hold callback fires on press, then at 10 Hz while held
            time.sleep(1.0)
            page.mouse.up()
            wait_for(lambda: teleop.loop.status().target[2] > start)
            raised = teleop.loop.status().target[2] - start
            wait_for(
                lambda: env.data.site_xpos[env.ids.tcp_site, 2] > z0 + 0.8 * raised
            )  # the impedance controller follows
            env_tcp = float(env.data.site_xpos[env.ids.tcp_site, 2])
            page.get_by_text("driven by viser client").wait_for(timeout=LONG)  # the status line took it
            page.screenshot(path=str(tmp_path / "teleop.png"))
        finally:
            browser.close()
    assert raised >= 0.02 - 1e-9  # at least one 2 cm step (software WebGL slows the page's repeat timer)
    assert env_tcp > z0 + 0.015  # and the robot went up
