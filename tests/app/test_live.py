"""The full `tract serve` stack on free loopback ports: HTTP via uvicorn, the viser websocket, GUI clicks."""

from __future__ import annotations

import asyncio
import time

import httpx
import numpy as np
from polling import wait_for

from app.viser_client import click, connect, receive


def positions(messages: list[dict], name: str) -> list[np.ndarray]:
    return [
        np.array(m["position"]) for m in messages if m["type"] == "SetPositionMessage" and m["name"] == name
    ]


def plot_data(messages: list[dict], uuid: str) -> list[list[np.ndarray]]:
    return [
        m["updates"]["data"]
        for m in messages
        if m["type"] == "GuiUpdateMessage" and m["uuid"] == uuid and "data" in m["updates"]
    ]


def test_scene_and_plots_stream_to_a_browser_client(stack):
    http = httpx.Client(base_url=stack.url, timeout=60)
    plots = stack.live.plots

    async def watch() -> tuple[list[dict], list[dict]]:
        ws = await connect(stack.config.viser_port)
        before = await receive(ws, 0.5)
        r = await asyncio.to_thread(http.post, "/api/session/start", json={"variant": "TF", "seed": 2})
        assert r.status_code == 200, r.text
        during = await receive(ws, 3.0)
        await ws.close()
        return before, during

    before, during = asyncio.run(watch())
    assert not [m for m in before if m["type"] == "MeshMessage"]  # no run yet, no scene
    meshes = [m for m in during if m["type"] == "MeshMessage"]
    assert len(meshes) >= 10 and any("panda0_link7" in m["name"] for m in meshes)

    link7 = positions(during, "/world/panda0_link7")
    assert len(link7) >= 5 and np.linalg.norm(link7[-1] - link7[0]) > 0.01  # the arm moved
    tcp = positions(during, "/tcp")
    assert tcp and np.allclose(tcp[-1], stack.session.latest.ee_pose[:3], atol=0.05)

    gamma = plot_data(during, plots.gamma._impl.uuid)
    phase = plot_data(during, plots.phase._impl.uuid)
    deficit = plot_data(during, plots.integrator._impl.uuid)
    assert len(gamma) >= 5 and len(phase) >= 5 and len(deficit) >= 5
    assert len(phase[-1][0]) > len(phase[0][0])  # the time axis grew
    assert not np.array_equal(gamma[0][1], gamma[-1][1])  # the route gate moved
    g = gamma[-1][1][:30]
    assert np.nanmax(g) <= 1.0 + 1e-9 and np.all(np.diff(g) >= -1e-12)  # a monotone CDF
    assert http.get("/api/session").json()["state"] == "running"


def test_gui_click_applies_the_command(stack):
    st = stack.session.start(stack.config.run)
    assert st.state == "running"

    async def press(label: str) -> float:
        ws = await connect(stack.config.viser_port)
        await receive(ws, 0.5)
        t0 = time.perf_counter()
        await click(ws, stack.controls.controls._impl.uuid, label)
        want = {"Pause": "paused", "Resume": "running"}[label]
        while stack.session.status.state != want:
            await asyncio.sleep(0.005)
        await ws.close()
        return time.perf_counter() - t0

    asyncio.run(press("Pause"))
    tick = stack.session.status.tick
    time.sleep(0.2)
    assert stack.session.status.tick == tick
    asyncio.run(press("Resume"))
    # the session flips its state inside resume(); the click handler writes the status line after
    wait_for(lambda: "running" in stack.controls.status.content, 5.0, "the status line's 'running'")


def test_two_tabs_watch_the_same_run(stack):
    stack.session.start(stack.config.run)

    async def two() -> list[list[dict]]:
        tabs = [await connect(stack.config.viser_port) for _ in range(2)]
        got = await asyncio.gather(*(receive(ws, 1.5) for ws in tabs))
        for ws in tabs:
            await ws.close()
        return got

    for messages in asyncio.run(two()):
        assert len(positions(messages, "/world/panda0_link7")) >= 3
