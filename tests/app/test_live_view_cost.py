"""What the live view costs, in headless Chromium with one and with three tabs (docs/dashboard.md,
"Live view cost").

Each configuration runs the real stack with the shipped T_F checkpoint in real time and measures
a window that starts when the board is first wiped (so the dirt texture changes on every tick):
frames per second of each tab's 3-D view (requestAnimationFrame callbacks in the viser frame,
time-stamped in the page and read after the run, since a busy page answers late), the updates
each tab receives (viser messages by type), Chromium's CPU and the test process's CPU per tick (the
stack runs in it; the websocket frames are only stored during the run and decoded after it). "before"
is the live view as it was (the board resent at every scene update), "after" the defaults (at
most ``SceneViewConfig.texture_hz``). The numbers go to ``artifacts/live_view_cost.json``; what
is asserted does not depend on the machine's speed: every tab gets the scene and the plots, and
the board texture arrives at most ``texture_hz`` times a second.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import psutil
import pytest
from chromium import chromium_context, needs_chromium
from standin_loop import make_stack

from app.live import LiveConfig
from app.loops import Catalog, control_loop_factory
from app.scene import SceneViewConfig
from app.viser_client import decode

ROOT = Path(__file__).resolve().parents[2]
WINDOW_S = 6.0
TABS = tuple(int(n) for n in os.environ.get("TRACT_LIVE_TABS", "1,3").split(","))
CONFIGS = {
    "before": LiveConfig(scene=SceneViewConfig(texture_hz=1000.0)),
    "after": LiveConfig(),
}
RAF = """() => {
  window.__frames = [];
  const f = () => { window.__frames.push(Date.now()); requestAnimationFrame(f); };
  f();
}"""

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(1800), needs_chromium]


def _chromium_cpu() -> float:
    total = 0.0
    for p in psutil.process_iter(["name"]):
        if "chrom" in (p.info["name"] or ""):
            try:
                total += sum(p.cpu_times()[:2])
            except psutil.NoSuchProcess:
                continue
    return total


def measure(tmp_path: Path, tabs: int, live: LiveConfig) -> dict:
    sync_api = pytest.importorskip("playwright.sync_api")
    stack = make_stack(tmp_path, control_loop_factory(Catalog()), live=live)
    me = psutil.Process()
    try:
        with sync_api.sync_playwright() as pw, chromium_context(pw) as (browser, guard):
            frames: list[list[tuple[float, bytes]]] = [[] for _ in range(tabs)]
            pages, views = [], []
            for i in range(tabs):
                page = browser.new_page()

                def on_ws(ws, box=frames[i]):
                    def keep(payload) -> None:
                        if isinstance(payload, bytes):
                            box.append((time.time(), payload))

                    ws.on("framereceived", keep)

                page.on("websocket", on_ws)
                page.goto(stack.url)
                page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=180_000)
                view = next(
                    f for f in page.frames if f.url.startswith(f"http://127.0.0.1:{stack.config.viser_port}")
                )
                view.evaluate(RAF)
                pages.append(page)
                views.append(view)
            pages[0].click("#start")
            deadline = time.monotonic() + 300.0
            while (rec := stack.session.latest) is None or not 0.0 < (rec.dirt_remaining or 0.0) <= 0.98:
                assert time.monotonic() < deadline, "the run never started wiping"
                pages[0].wait_for_timeout(20)  # sync playwright delivers events only inside its calls
            c0, s0, t0 = _chromium_cpu(), sum(me.cpu_times()[:2]), stack.session.status.tick
            w0 = time.time()
            pages[0].wait_for_timeout(1000 * WINDOW_S)
            w1, ticks = time.time(), stack.session.status.tick - t0
            s1, c1 = sum(me.cpu_times()[:2]), _chromium_cpu()
            drawn = [v.evaluate("() => window.__frames") for v in views]
            guard.check()
    finally:
        stack.close()
    assert ticks > 0, f"no tick inside the window: {stack.session.status}"
    w, per_tab = w1 - w0, []
    for i in range(tabs):
        kinds: dict[str, int] = {}
        inside = [payload for t, payload in frames[i] if w0 <= t < w1]
        for frame in inside:
            for m in decode(frame):
                kind = m["type"]
                if kind == "SceneNodeUpdateMessage" and m["name"].endswith("/texture"):
                    kind = "texture"
                kinds[kind] = kinds.get(kind, 0) + 1
        per_tab.append(
            {
                "fps": sum(w0 <= t / 1000.0 < w1 for t in drawn[i]) / w,
                "kB_per_s": sum(map(len, inside)) / w / 1e3,
                "messages_per_s": {k: round(n / w, 1) for k, n in sorted(kinds.items())},
            }
        )
    return {
        "tabs": tabs,
        "window_s": w,
        "ticks_per_s": ticks / w,
        "server_cpu_ms_per_tick": 1000.0 * (s1 - s0) / ticks,
        "chromium_cpu_cores": (c1 - c0) / w,
        "per_tab": per_tab,
    }


def test_live_view_cost_with_one_and_three_tabs(tmp_path):
    catalog = Catalog()
    if not any(catalog.arch(p) == "tract" for p in catalog.checkpoints().values()):
        pytest.skip("needs the shipped TRACT checkpoint (a run that wipes)")
    results = []
    for tabs in TABS:
        for name, live in CONFIGS.items():
            r = measure(tmp_path / f"{name}{tabs}", tabs, live) | {"config": name}
            results.append(r)
            print(json.dumps(r))
            for tab in r["per_tab"]:
                kinds = tab["messages_per_s"]
                assert kinds.get("SetPositionMessage", 0) > 0 and kinds.get("GuiUpdateMessage", 0) > 0
                if name == "after":  # the cap, plus one for a resend at each end of the window
                    assert kinds.get("texture", 0) <= live.scene.texture_hz + 1.0 / WINDOW_S + 1e-9
    out = ROOT / "artifacts" / "live_view_cost.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=1))
