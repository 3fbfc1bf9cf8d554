"""Teleop mode in the real dashboard stack: a scripted viser client drives it, the JSON API, kill -9.

The stack is mounted exactly as ``tract serve`` mounts it (the session's factory wrapped by
``Teleop.factory``, ``Teleop.attach`` for the panel, ``teleop_router`` on the app); policy runs use
the dashboard tests' stand-in loop.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import msgspec
import numpy as np
import pytest
from fastapi.testclient import TestClient
from mink.lie import SO3
from polling import wait_for
from standin_loop import stand_in_factory

from app.rerun_viewer import free_port
from app.session import SessionConfig, State
from app.stack import ServeConfig, Stack
from app.teleop import TeleopAppConfig
from app.teleop_input import SHORTCUTS, shortcuts_markdown
from app.teleop_panel import RED
from app.viser_client import click, connect, receive
from tract_core.data.lerobot import LeRobotDataset, LeRobotWriter
from tract_core.sim.expert import run_expert_episode
from tract_core.spaces import matrix_from_rotvec
from tract_core.task_graph import WIPING_GRAPH
from tract_core.teleop import RecState

ROOT = Path(__file__).resolve().parents[2]
GIZMO = "/teleop/target"


class Rig:
    """The dashboard stack with teleop mounted, on free loopback ports."""

    def __init__(self, tmp: Path, record: bool = False, **teleop) -> None:
        config = ServeConfig(
            port=free_port(),
            viser_port=free_port(),
            results=tmp / "results",
            session=SessionConfig(recordings=tmp / "recordings", record=record),
            teleop=TeleopAppConfig(datasets=tmp / "data", **teleop),
        )
        self.stack = Stack(config, stand_in_factory())
        self.teleop, self.panel = self.stack.teleop, self.stack.teleop_panel

    @property
    def viser_port(self) -> int:
        return self.stack.viser.get_port()

    def close(self) -> None:
        self.stack.close()


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    yield r
    r.close()


class Browser:
    """What a browser tab knows: element uuids by (folder, label) and the markdown it was sent."""

    def __init__(self, ws) -> None:
        self.ws = ws
        self.folders: dict[str, str] = {}
        self.ids: dict[tuple[str | None, str], str] = {}
        self.markdown: list[str] = []
        self.scene: list[dict] = []
        self.commands: dict[str, str] = {}  # hotkey -> command uuid

    @classmethod
    async def open(cls, port: int) -> Browser:
        b = cls(await connect(port))
        await b.listen(1.0)
        return b

    async def listen(self, seconds: float) -> None:
        for m in await receive(self.ws, seconds):
            t, props = m["type"], m.get("props", {})
            if t == "GuiFolderMessage":
                self.folders[m["uuid"]] = props["label"]
            if "label" in props and "container_uuid" in m:
                self.ids[(self.folders.get(m["container_uuid"]), props["label"])] = m["uuid"]
            if t == "GuiUpdateMessage" and "_markdown" in m["updates"]:
                self.markdown.append(m["updates"]["_markdown"])
            if t == "SceneNodeUpdateMessage" and m["name"].startswith("/teleop"):
                self.scene.append(m)
            if t == "RegisterCommandMessage":
                self.commands[props["hotkey"]] = m["uuid"]
            if t == "GuiMarkdownMessage":
                self.markdown.append(props["_markdown"])

    async def press(self, folder: str, label: str, value: object = True, settle: float = 0.3) -> None:
        await click(self.ws, self.ids[(folder, label)], value)
        await self.listen(settle)

    async def hold(self, folder: str, label: str, repeats: int, hz: float = 10.0) -> None:
        """What the browser sends while a button is held: one hold message per period."""
        for _ in range(repeats):
            await self._send(
                {"type": "GuiButtonHoldMessage", "uuid": self.ids[(folder, label)], "frequency": hz}
            )
            await self.listen(1.0 / hz)

    async def key(self, hotkey: str, settle: float = 0.3) -> None:
        """What the browser sends when a hotkey (a viser command) is pressed."""
        await self._send({"type": "CommandTriggerMessage", "uuid": self.commands[hotkey]})
        await self.listen(settle)

    async def click_scene(self, origin: np.ndarray, direction: np.ndarray, settle: float = 0.3) -> None:
        """A click in the 3-D view, as the browser reports it: the camera ray through the pixel."""
        ray = {"ray_origin": tuple(map(float, origin)), "ray_direction": tuple(map(float, direction))}
        message = {"type": "ScenePointerMessage", "event_type": "click", "screen_pos": ((0.5, 0.5),)}
        await self._send(message | ray | {"modifier": None})
        await self.listen(settle)

    async def grab(self) -> None:
        await self._send({"type": "TransformControlsDragStartMessage", "name": GIZMO, "owner": ""})

    async def move(self, position: np.ndarray, wxyz: np.ndarray) -> None:
        """One pose update of a gizmo drag, as the browser reports it."""
        pose = {"position": tuple(float(v) for v in position), "wxyz": tuple(float(v) for v in wxyz)}
        await self._send({"type": "TransformControlsUpdateMessage", "name": GIZMO, "owner": ""} | pose)

    async def release(self) -> None:
        await self._send({"type": "TransformControlsDragEndMessage", "name": GIZMO, "owner": ""})
        await self.listen(0.2)

    async def drag(
        self, start: np.ndarray, end: np.ndarray, wxyz: np.ndarray, steps: int, release: bool = True
    ):
        await self.grab()
        for s in np.linspace(0.0, 1.0, steps):
            await self.move(start + s * (end - start), wxyz)
            await self.listen(0.05)
        if release:
            await self.release()

    async def _send(self, message: dict) -> None:
        await self.ws.send(msgspec.msgpack.encode(message))


async def until(predicate, browser: Browser | None = None, timeout: float = 30.0, poll: float = 0.1) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            mine = (
                [m for m in browser.markdown if m.startswith(("**teleop", "**refused", "saved"))]
                if browser
                else []
            )
            seen = mine[-2:]
            raise AssertionError(f"condition not reached in time; the panel last showed {seen}")
        if browser is not None:
            await browser.listen(poll)
        else:
            await asyncio.sleep(poll)


def test_a_scripted_client_records_labels_and_saves_an_episode(rig):
    teleop = rig.teleop

    def frames() -> int:
        return teleop.loop.status().frames

    async def session() -> Browser:
        b = await Browser.open(rig.viser_port)
        await b.press("Record", "episode", "Record")
        await until(lambda: frames() > 0, b)
        st = teleop.loop.status()
        start, wxyz = st.attractor[:3], st.target[3:]
        await b.drag(start, start + np.array([0.06, 0.04, -0.10]), wxyz, steps=20)
        await until(lambda: frames() >= 30, b)
        await b.press("Record", "label", "Next phase")
        answered = frames()  # the press took effect by now
        await until(lambda: frames() >= 40, b)
        await b.press("Record", "label", "Re-wipe (P4->P2)")  # illegal from P1
        await b.hold("Motion", "-z", repeats=6)  # 6 x 5 mm
        await b.drag(
            teleop.loop.status().target[:3], np.array([0.5, 0.0, -0.4]), wxyz, steps=5, release=False
        )
        await until(lambda: teleop.loop.status().clamps["workspace"], b)  # the gizmo is below the box
        await b.release()  # snaps the gizmo into the box
        lo = teleop.config.env.workspace_lo[2]
        await until(lambda: teleop.loop.status().attractor[2] < lo + 1e-6, b)
        await b.press("Record", "episode", "Stop")
        pressed = int(np.argmax(teleop.loop.timeline()[0] == 1))
        await b.press("Timeline", "phase", "P1")  # correct the labels on the timeline
        await b.press("Timeline", "frames", (0, 4))
        await b.press("Timeline", "Set label of range")  # refused: the episode would start in P1
        await b.press("Timeline", "frames", (pressed - 5, pressed - 1))
        await b.press("Timeline", "Set label of range")  # P1 starts 5 frames earlier
        await b.press("Record", "episode", "Save")
        await until(lambda: any("saved episode 0" in m for m in b.markdown), b)
        await b.ws.close()
        return b, pressed, answered

    b, pressed, answered = asyncio.run(session())
    assert 30 <= pressed <= answered  # the label took effect when "Next phase" was pressed
    assert any("relabel refused: an episode starts in P0, not P1" in m for m in b.markdown)
    assert any("re-wipe refused: P1 has no rework edge" in m for m in b.markdown)  # shown in the panel
    colours = [tuple(m["updates"]["color"]) for m in b.scene if "color" in m["updates"]]
    assert RED in colours  # the attractor marker turned red at the workspace box
    assert teleop.loop.status().target[2] == pytest.approx(teleop.config.env.workspace_lo[2])  # snapped

    ds = LeRobotDataset(teleop.dataset_path("teleop"))
    row = ds.episodes.row(0, named=True)
    assert len(ds) == 1 and row["source"] == "teleop" and row["phase_sequence"] == [0, 1]
    ep = ds.episode(0)
    assert WIPING_GRAPH.is_legal_sequence(ep.phase.tolist()) and ep.meta["source"] == "teleop"
    assert int(np.argmax(ep.phase == 1)) == pressed - 5  # as corrected on the timeline
    lowest = ep.action[:, 2].min()
    assert lowest == pytest.approx(teleop.config.env.workspace_lo[2], abs=1e-6)  # clamped, not below
    assert ep.state[:, 2].min() < ep.state[0, 2] - 0.12  # the robot followed the gizmo down
    assert ep.images["external"].shape[1:] == (64, 64, 3)


def test_one_tab_drives_the_others_watch(rig):
    teleop = rig.teleop

    async def session() -> tuple[Browser, Browser, int, int]:
        a = await Browser.open(rig.viser_port)
        await a.press("Teleop", "Teleop mode")
        await until(lambda: teleop.active, a)
        owner = teleop.owner
        b = await Browser.open(rig.viser_port)
        watcher = next(cid for cid in rig.stack.viser.get_clients() if cid != owner)
        before = teleop.loop.status().target.copy()
        await b.drag(before[:3], before[:3] + 0.1, before[3:], steps=3)
        await b.press("Record", "episode", "Record")
        await b.press("Record", "dataset", "elsewhere")
        await b.listen(0.5)
        assert teleop.owner == owner and teleop.loop.status().recording is RecState.IDLE
        assert rig.panel.dataset.value == "teleop"  # the watcher's edit of a shared input was undone
        np.testing.assert_allclose(teleop.loop.status().target, before)  # the watcher's drag was undone
        await b.press("Teleop", "control", "Take control")
        await a.ws.close()
        await until(lambda: teleop.owner is None, b)  # released when the owner's tab closed
        await b.press("Teleop", "control", "Take control")
        await b.ws.close()
        return a, b, owner, watcher

    _, b, owner, watcher = asyncio.run(session())
    refusal = f"viser client {owner} drives teleop (you are client {watcher}); watch only"
    assert any(refusal in m for m in b.markdown)
    assert any(f"driven by viser client {owner}" in m for m in b.markdown)  # the watcher sees who drives
    assert teleop.owner == watcher or teleop.owner is None  # b took over, then closed its tab too


def test_keys_clicks_run_pause_and_speed_from_a_viser_tab(rig):
    teleop, session = rig.teleop, rig.stack.session

    def st():
        return teleop.loop.status()

    async def drive() -> Browser:
        b = await Browser.open(rig.viser_port)
        assert set(b.commands) == {s.key for s in SHORTCUTS}  # every row of the table is a hotkey
        assert any(shortcuts_markdown() in m for m in b.markdown)  # and the folder lists them all
        await b.press("Teleop", "Teleop mode")
        await until(lambda: teleop.active and st().tick > 3, b)
        await b.press("Teleop", "speed", "0.5x")
        await until(lambda: session.status.rate == 0.5, b)
        await b.key("P")
        await until(lambda: session.status.state is State.PAUSED, b)
        await b.key("G")
        await until(lambda: st().gripper == 1.0, b)
        before = st().target
        await b.key("U")
        await until(lambda: st().target[2] != before[2], b)
        np.testing.assert_allclose(st().target[:3], before[:3] + np.array([0.0, 0.0, 0.005]))  # the 5 mm step
        z = st().target[2]
        want, camera = np.array([0.45, 0.12, z]), np.array([1.25, -0.85, 0.75])
        await b.click_scene(camera, 2.0 * (want - camera))  # any length: a direction
        await until(lambda: st().target[0] != before[0], b)
        np.testing.assert_allclose(st().target[:3], want, atol=1e-9)  # on the target's height
        np.testing.assert_allclose(st().target[3:], before[3:])  # the orientation is kept
        await b.click_scene(camera, np.array([-0.5, 0.3, 0.2]))  # above the horizon
        await b.click_scene(camera, np.array([-1.0, 1.0, -0.2]))  # meets the plane outside the box
        hi = teleop.config.env.workspace_hi
        await until(lambda: st().target[1] == pytest.approx(hi[1]), b)  # snapped into the workspace
        await b.key("P")
        await until(lambda: session.status.state is State.RUNNING, b)
        await b.key("R")
        await until(lambda: st().frames > 3, b)
        await b.key("N")
        await until(lambda: st().label == 1, b)
        await b.key("X")
        await until(lambda: st().recording is RecState.STOPPED, b)
        await b.key("Z")
        await until(lambda: st().recording is RecState.IDLE, b)
        await b.key("R")
        await until(lambda: st().frames > 3, b)
        await b.key("X")
        await until(lambda: st().recording is RecState.STOPPED, b)
        await b.key("V")
        await until(lambda: any("saved episode 0" in m for m in b.markdown), b)
        await b.ws.close()
        return b

    b = asyncio.run(drive())
    assert any("the click ray does not meet the target's plane" in m for m in b.markdown)
    assert any("sim **paused**" in m for m in b.markdown)
    assert any("sim **running** at 0.5x" in m for m in b.markdown)


def test_pausing_a_recording_records_nothing_and_is_not_idle(tmp_path):
    """Paused, the loop does not tick: no frame, and no idle time (it is counted in sim time)."""
    rig = Rig(tmp_path, idle_timeout=1.0)
    teleop, session = rig.teleop, rig.stack.session
    try:
        with TestClient(rig.stack.app) as c:
            c.post("/api/teleop/record").raise_for_status()
            wait_for(lambda: teleop.loop.status().frames >= 5)
            t = c.post("/api/teleop/run", json={"running": False}).json()
            assert t["sim_state"] == "paused"
            frames, sim_time = t["frames"], session.status.sim_time
            time.sleep(1.5)  # longer than the idle timeout, in wall time
            assert (teleop.loop.status().frames, session.status.sim_time) == (frames, sim_time)
            assert c.post("/api/teleop/run").json()["sim_state"] == "running"  # no body: flips
            wait_for(lambda: teleop.loop.status().frames > frames + 30)  # a recording is never idle
            c.post("/api/teleop/stop").raise_for_status()
            c.post("/api/teleop/discard").raise_for_status()
            c.post("/api/teleop/mode").raise_for_status()
            wait_for(lambda: session.status.tick > 0)
            session.pause()  # not a teleop request: the idle count goes on, in sim time
            time.sleep(1.5)
            session.resume()
            time.sleep(0.3)
            assert session.status.state is State.RUNNING  # a wall-clock count would have ended it
            wait_for(lambda: session.status.state is State.ENDED)
            assert "teleop idle for 1 s of sim time" in session.status.reason
    finally:
        rig.close()


def test_teleop_run_rate_gripper_and_nudge_api(rig):
    teleop = rig.teleop
    with TestClient(rig.stack.app) as c:
        r = c.post("/api/teleop/run")
        assert r.status_code == 409 and "teleop mode is off" in r.json()["detail"]
        controls = c.get("/api/teleop/controls").json()
        assert [s["key"] for s in controls["shortcuts"]] == [s.key for s in SHORTCUTS]
        assert controls["rates"] == [0.25, 0.5, 0.75, 1.0]
        for path in ("/api/teleop/rate", "/api/session/rate"):
            for body in (
                {"rate": 0},
                {"rate": 0.2},
                {"rate": 1.5},
                {"rate": "fast"},
                {},
                {"rate": 1, "x": 1},
            ):
                r = c.put(path, json=body)
                detail = r.json()["detail"]
                assert r.status_code == 422 and isinstance(detail, str) and "\n" not in detail, (body, detail)
            r = c.put(path, content=b'{"rate": NaN}', headers={"Content-Type": "application/json"})
            assert r.status_code == 422
        assert "rate" in c.put("/api/session/rate", json={"rate": 0.2}).json()["detail"]
        assert c.put("/api/session/rate", json={"rate": 0.75}).json()["rate"] == 0.75
        c.post("/api/teleop/mode").raise_for_status()
        t = c.put("/api/teleop/rate", json={"rate": 0.25}).json()
        assert (t["rate"], c.get("/api/session").json()["rate"]) == (0.25, 0.25)
        assert c.post("/api/teleop/gripper", json={"closed": True}).json()["gripper"] == 1.0
        assert c.post("/api/teleop/gripper").json()["gripper"] == 0.0  # no body: flips
        z = c.get("/api/teleop").json()["target"][2]
        t = c.post("/api/teleop/nudge", json={"axis": "+z", "step": 0.01}).json()
        assert t["target"][2] == pytest.approx(z + 0.01)
        for body in ({"axis": "+w"}, {"axis": "+z", "step": 0.5}, {"axis": "+z", "step": 0}):
            assert c.post("/api/teleop/nudge", json=body).status_code == 422
        assert c.post("/api/teleop/run", json={"running": False}).json()["sim_state"] == "paused"
        r = c.post("/api/teleop/run", json={"running": False})
        assert r.status_code == 409 and "cannot go to paused from paused" in r.json()["detail"]
        teleop.owner = 7  # a viser tab drives teleop
        for method, path, body in (
            ("PUT", "/api/teleop/rate", {"rate": 1.0}),
            ("POST", "/api/teleop/run", {}),
            ("POST", "/api/teleop/gripper", {}),
            ("POST", "/api/teleop/nudge", {"axis": "-x"}),
        ):
            r = c.request(method, path, json=body)
            assert r.status_code == 409 and "driven by viser client 7" in r.json()["detail"]


def test_teleop_api(rig, tmp_path):
    teleop = rig.teleop
    with TestClient(rig.stack.app) as c:
        assert c.get("/api/teleop").json() is None
        assert "/api/teleop/record" in c.get("/openapi.json").json()["paths"]
        assert c.post("/api/session/reset", json={"scene": "randomized"}).json()["scene"] == "randomized"
        for body in ({"seed": -1}, {"seed": True}, {"friction": "icy"}, {"speed": "max"}):
            assert c.post("/api/teleop/record", json=body).status_code == 422
        st = c.post("/api/teleop/record", json={"seed": 4}).json()
        assert (st["active"], st["recording"], st["seed"]) == (True, "recording", 4)
        r = c.post("/api/teleop/label", json={"event": "rewipe"})
        assert r.status_code == 409 and "re-wipe refused" in r.json()["detail"]
        assert c.post("/api/teleop/label", json={"event": "next", "phase": 1}).status_code == 422
        assert c.post("/api/teleop/label", json={"phase": 9}).status_code == 422
        assert c.post("/api/teleop/save").status_code == 409  # still recording
        wait_for(lambda: teleop.loop.status().frames >= 5)
        assert c.post("/api/teleop/label", json={"event": "next"}).json() == {"label": 1}
        wait_for(lambda: teleop.loop.status().frames >= 10)
        st = c.post("/api/teleop/stop").json()
        assert st["recording"] == "stopped" and st["phase_sequence"] == [0, 1]
        n = st["frames"]
        r = c.put("/api/teleop/timeline", json={"start": 0, "stop": 2, "phase": 1})
        assert r.status_code == 409 and "starts in P0" in r.json()["detail"]
        labels = c.put("/api/teleop/timeline", json={"start": 3, "stop": n, "phase": 1}).json()["labels"]
        assert labels == [0, 0, 0] + [1] * (n - 3)
        for bad in ("/abs", "../up", "a/../../up", ".hidden"):
            assert c.post("/api/teleop/save", json={"dataset": bad}).status_code == 422
        outside = tmp_path / "outside"
        outside.mkdir()
        teleop.config.datasets.mkdir(parents=True)
        (teleop.config.datasets / "link").symlink_to(outside)
        r = c.post("/api/teleop/save", json={"dataset": "link"})
        assert r.status_code == 400 and "relative path under" in r.json()["detail"]
        assert c.post("/api/teleop/save", json={"dataset": "mine/d1"}).json()["episode_index"] == 0
        saved = LeRobotDataset(teleop.dataset_path("mine/d1"))
        assert saved.episodes["scene"].to_list() == ["randomized"]  # teleop runs in the session's scene
        rows = c.get("/api/teleop/episodes", params={"dataset": "mine/d1"}).json()
        assert [(r["source"], r["length"], r["phase_sequence"]) for r in rows] == [("teleop", n, [0, 1])]
        assert c.get("/api/teleop/episodes", params={"dataset": "nope"}).status_code == 404
        assert c.delete("/api/teleop/episodes/1", params={"dataset": "mine/d1"}).status_code == 404
        assert c.delete("/api/teleop/episodes/0", params={"dataset": "mine/d1"}).json() == []
        assert len(LeRobotDataset(teleop.dataset_path("mine/d1"))) == 0  # rewritten, still loadable
        teleop.owner = 7  # a viser tab drives teleop
        r = c.post("/api/teleop/record")
        assert r.status_code == 409 and "driven by viser client 7" in r.json()["detail"]


SERVER = """
import sys
from pathlib import Path
from app.loops import Catalog, control_loop_factory
from app.session import SessionConfig, State
from app.stack import ServeConfig, Stack
from app.teleop import TeleopAppConfig

root, port, viser_port = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
catalog = Catalog(dirs=())
config = ServeConfig(port=port, viser_port=viser_port, results=root / "results",
                     session=SessionConfig(recordings=root / "recordings", record=False),
                     teleop=TeleopAppConfig(datasets=root))
Stack(config, control_loop_factory(catalog), catalog).serve()
"""


def test_kill_9_mid_episode_loses_only_that_episode(tmp_path):
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVER, str(tmp_path), str(port), str(free_port())],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60.0) as c:
            wait_for(lambda: _up(c), timeout=120.0)

            def frames() -> int:
                return c.get("/api/teleop").json()["frames"]

            for seed in (0, 1):
                c.post("/api/teleop/record", json={"seed": seed}).raise_for_status()
                wait_for(lambda: frames() >= 15)
                c.post("/api/teleop/stop").raise_for_status()
                assert c.post("/api/teleop/save").json()["episode_index"] == seed
            c.post("/api/teleop/record", json={"seed": 2}).raise_for_status()
            wait_for(lambda: frames() >= 15)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    ds = LeRobotDataset(tmp_path / "teleop")
    assert ds.episodes["seed"].to_list() == [0, 1]  # the episode in flight is gone, nothing else
    assert ds.frames["index"].to_list() == list(range(ds.num_frames))
    for i in range(2):
        assert len(ds.video(i, "wrist")) == ds.episodes["length"][i]


def _up(c: httpx.Client) -> bool:
    try:
        return c.get("/api/teleop").status_code == 200
    except httpx.TransportError:
        return False


@pytest.mark.slow
def test_an_episode_driven_through_the_gizmo_trains_beside_a_scripted_one(rig, tmp_path):
    """The scripted expert's attractor path, replayed as gizmo drags, labelled with the panel's buttons.

    The client paces itself by the recorded frame count (one pose update per tick), presses the
    gripper buttons and "Next phase" / "Re-wipe" where the expert's labels change, then saves into a
    dataset that already holds the expert's own episode; `tract train` trains on both.
    """
    seed, teleop = 7, rig.teleop
    scripted = run_expert_episode(seed)
    root = teleop.dataset_path("mixed")
    LeRobotWriter(root).append(scripted)

    def frames() -> int:
        return teleop.loop.status().frames

    async def replay() -> None:
        b = await Browser.open(rig.viser_port)
        await b.press("Teleop", "seed", seed)
        await b.press("Teleop", "Teleop mode")
        await until(lambda: teleop.active, b)
        await b.press("Motion", "lock pad-down", False)  # follow the expert's orientation exactly
        await b.press("Record", "episode", "Record", settle=0.0)
        await until(lambda: teleop.loop.status().recording is RecState.RECORDING, b, poll=0.005)
        await b.grab()
        gripper, label = 0.0, 0
        for k, (action, phase) in enumerate(zip(scripted.action, scripted.phase, strict=True)):
            await until(lambda k=k: frames() >= k, b, timeout=60.0, poll=0.005)
            if action[6] != gripper:
                gripper = float(action[6])
                await b.press("Motion", "gripper", "Close" if gripper > 0.5 else "Open", settle=0.0)
            if phase != label:
                event = "Re-wipe (P4->P2)" if WIPING_GRAPH.is_rework(label, int(phase)) else "Next phase"
                label = int(phase)
                await b.press("Record", "label", event, settle=0.0)
            await b.move(action[:3], SO3.from_matrix(matrix_from_rotvec(action[3:6])).wxyz)
        await b.release()
        await b.press("Record", "episode", "Stop")
        await b.press("Record", "dataset", "mixed")
        await b.press("Record", "episode", "Save", settle=0.0)
        await until(lambda: any("saved episode 1" in m for m in b.markdown), b)
        await b.ws.close()

    asyncio.run(replay())
    ds = LeRobotDataset(root)
    rows = ds.episodes.to_dicts()
    assert [r["source"] for r in rows] == ["scripted", "teleop"]
    assert set(ds.frames["source"].unique()) == {"scripted", "teleop"}  # the column that tells them apart
    mouse = rows[1]
    assert WIPING_GRAPH.is_legal_sequence(ds.episode(1).phase.tolist())
    assert mouse["phase_sequence"] == rows[0]["phase_sequence"]
    print(
        f"\nteleop episode: {mouse['length']} frames, phases {mouse['phase_sequence']}, "
        f"success {mouse['success']}, wipe completion {mouse['wipe_completion']:.1f}% "
        f"(scripted: {rows[0]['length']} frames, {rows[0]['wipe_completion']:.1f}%)"
    )
    out = tmp_path / "checkpoint"
    train = [sys.executable, "-m", "tract_core.cli", "train", "--data", str(root), "--arch", "tract"]
    subprocess.run(
        [*train, "--out", str(out), "--steps-scale", "0.002", "--no-progress"], check=True, cwd=ROOT
    )
    assert (out / "model.safetensors").is_file()


def test_teleop_mode_nobody_drives_ends_and_its_recording_closes(tmp_path):
    """Teleop mode ignores the episode's time limit (the operator ends it): unattended, it would tick
    and grow its .rrd forever."""
    rig = Rig(tmp_path, record=True, idle_timeout=2.0)
    try:
        with TestClient(rig.stack.app) as c:
            c.post("/api/teleop/mode").raise_for_status()
            session = rig.stack.session
            t0 = time.monotonic()
            while time.monotonic() - t0 < 3.0:  # driving keeps it going past the timeout
                rig.teleop.nudge(np.array([0.0, 0.0, 0.001]), None)
                time.sleep(0.3)
            assert session.status.state.value == "running"
            wait_for(lambda: session.status.state.value == "ended", timeout=30)
            st = c.get("/api/session").json()
            assert "teleop idle for" in st["reason"]
            assert c.get("/api/teleop").json()["active"] is False
            recording = tmp_path / "recordings" / st["recording"]
            size = recording.stat().st_size
            time.sleep(1.0)
            assert (recording.stat().st_size, session.status.tick) == (size, st["tick"])
            r = c.post("/api/teleop/label", json={"event": "next"})
            assert r.status_code == 409
    finally:
        rig.close()
