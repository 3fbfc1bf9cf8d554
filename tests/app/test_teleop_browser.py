"""Headless Chromium drives teleop: the viser panel ("Teleop mode", a held "+z" button lifts the
robot), and the page's own Teleop panel and keys over the JSON API."""

from __future__ import annotations

import time

import pytest
from chromium import CHROMIUM, FLAGS, chromium_context, needs_chromium
from polling import wait_for
from standin_loop import make_stack
from test_teleop_app import rig  # noqa: F401  (rig: the stack with teleop mounted)

from app.session import State
from app.teleop import TeleopAppConfig
from tract_core.data.lerobot import LeRobotDataset
from tract_core.teleop import RecState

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


def test_the_pages_teleop_panel_and_keys_drive_teleop(tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api")
    stack = make_stack(tmp_path, teleop=TeleopAppConfig(datasets=tmp_path / "data"))
    teleop, session = stack.teleop, stack.session

    def st():
        return teleop.loop.status()

    try:
        with sync_api.sync_playwright() as pw, chromium_context(pw) as (browser, guard):
            page = browser.new_page()
            page.goto(stack.url, timeout=LONG)
            page.wait_for_selector("#teleop-keys li", state="attached", timeout=LONG)  # /api/teleop/controls
            page.click("button[data-teleop='mode']")
            wait_for(lambda: teleop.active and st().tick > 3)
            page.select_option("#teleop-rate", "0.5")
            wait_for(lambda: session.status.rate == 0.5)
            page.click("button[data-teleop='run'][data-body*='false']")  # Pause
            wait_for(lambda: session.status.state is State.PAUSED)
            page.wait_for_function(
                "document.getElementById('teleop-status').dataset.sim === 'paused'", timeout=LONG
            )
            z = st().target[2]
            page.click("#teleop h2")  # the focus on the page, in no field
            page.keyboard.press("u")  # +z by the page's step (5 mm)
            wait_for(lambda: st().target[2] > z)
            assert st().target[2] == pytest.approx(z + 0.005)
            page.keyboard.press("p")
            wait_for(lambda: session.status.state is State.RUNNING)
            page.click("button[data-teleop='gripper'][data-body*='true']")
            wait_for(lambda: st().gripper == 1.0)
            page.click("button[data-teleop='record']")
            wait_for(lambda: st().frames > 3)
            page.keyboard.press("n")
            wait_for(lambda: st().label == 1)
            page.keyboard.press("x")
            wait_for(lambda: st().recording is RecState.STOPPED)
            page.click("button[data-teleop='save']")
            wait_for(lambda: st().recording is RecState.IDLE)
            saved = LeRobotDataset(teleop.dataset_path("teleop"))
            assert saved.episodes["phase_sequence"].to_list() == [[0, 1]]
            page.locator("#teleop-dataset").press_sequentially("pz")  # typing in a field is not a key
            time.sleep(0.5)
            assert session.status.state is State.RUNNING and page.locator("#teleop-error").is_hidden()
            guard.check()  # before the refusal below, whose 409 the console reports
            teleop.owner = 7  # a viser tab drives teleop: the page's requests are refused, with the reason
            page.click("button[data-teleop='label'][data-body*='next']")
            page.wait_for_selector("#teleop-error:not([hidden])", timeout=LONG)
            assert "driven by viser client 7" in page.inner_text("#teleop-error")
    finally:
        stack.close()
