"""The viser scene built from the real MuJoCo model follows data.xpos/xquat and the dirt texture."""

from __future__ import annotations

import asyncio

import cv2
import mujoco
import numpy as np
import pytest
import viser

from app.rerun_viewer import free_port
from app.scene import SceneView, SceneViewConfig
from app.viser_client import connect, receive
from tract_core.sim.scene import DASHBOARD_GEOMGROUP, SceneIds, build_model
from tract_core.telemetry import TickRecord


@pytest.fixture(scope="module")
def world():
    model = build_model()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    view = SceneView(server)
    view.build(model, data)
    yield server, view, model, data
    server.stop()


def test_every_visible_geom_is_a_mesh_under_its_body(world):
    _, view, model, _ = world
    visible = [
        g
        for g in range(model.ngeom)
        if DASHBOARD_GEOMGROUP[model.geom_group[g]] and model.geom_rgba[g, 3] > 0
    ]
    link7 = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "panda0_link7")
    assert link7 in view._dynamic  # the arm moves; the board and the holder do not
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "board") not in view._dynamic
    meshes = [g for g in visible if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
    tris = sum(int(model.mesh_facenum[model.geom_dataid[g]]) for g in meshes)
    assert tris > 100_000  # the full Panda visual meshes go to the browser
    assert len(view._frames) == len({int(model.geom_bodyid[g]) for g in visible})


def test_update_moves_bodies_and_frames(world):
    _, view, model, data = world
    ids = SceneIds.of(model)
    data.qpos[ids.arm_qpos] += 0.3
    mujoco.mj_forward(model, data)
    ee = np.r_[data.site_xpos[ids.tcp_site], 1.0, 0.0, 0.0, 0.0]
    rec = TickRecord(tick=0, time_s=0.0, episode=0, variant="TF", ee_pose=ee, attractor_pose=ee + 0.01)
    rec.policy_action, rec.command, rec.correction = np.zeros(7), np.r_[0.01, 0, 0, 0, 0, 0, 0], np.zeros(6)
    view.update(data, rec, texture_version=0)
    for b, frame in zip(view._dynamic, view._dynamic_frames, strict=True):
        np.testing.assert_allclose(frame.position, data.xpos[b])
        np.testing.assert_allclose(frame.wxyz, data.xquat[b])
    np.testing.assert_allclose(view._ee.position, ee[:3])
    assert view._arrow.visible
    np.testing.assert_allclose(view._arrow.points[0, 1], [view.config.arrow_gain * 0.01, 0, 0], atol=1e-6)


def test_texture_is_resent_only_when_its_version_changes(world):
    server, view, model, data = world
    ids = SceneIds.of(model)
    adr, n = model.tex_adr[ids.dirt_tex], model.tex_width[ids.dirt_tex]
    texture = model.tex_data[adr : adr + n * n * 3].reshape(n, n, 3)

    def texture_updates(messages: list[dict]) -> list[np.ndarray]:
        out = []
        for m in messages:
            if m["type"] == "SceneNodeUpdateMessage" and m["name"].endswith("/texture"):
                png = np.frombuffer(bytes(m["updates"]["_data"]), np.uint8)
                out.append(cv2.cvtColor(cv2.imdecode(png, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB))
        return out

    async def watch() -> tuple[list, list, list]:
        ws = await connect(server.get_port())
        await receive(ws, 0.5)  # the initial scene state
        texture[:10, :20] = (0, 0, 255)  # blue strip at the far (+y) left corner
        view.update(data, None, texture_version=1)
        first = texture_updates(await receive(ws, 0.5))
        texture[:10, :20] = (255, 0, 0)  # red now, but the version is not bumped
        view.update(data, None, texture_version=1)
        unchanged = texture_updates(await receive(ws, 0.5))
        view.update(data, None, texture_version=2)
        second = texture_updates(await receive(ws, 0.5))
        await ws.close()
        return first, unchanged, second

    first, unchanged, second = asyncio.run(watch())
    assert len(first) == 1 and len(unchanged) == 0 and len(second) == 1
    np.testing.assert_array_equal(first[0][:10, :20], np.full((10, 20, 3), (0, 0, 255)))
    np.testing.assert_array_equal(second[0], texture)


def test_a_changing_texture_is_resent_at_most_texture_hz(world):
    """The board changes on every tick of a wipe; it is resent at the cap, and in full at a flush."""
    _, _, model, data = world
    ids = SceneIds.of(model)
    adr, n = model.tex_adr[ids.dirt_tex], model.tex_width[ids.dirt_tex]
    texture = model.tex_data[adr : adr + n * n * 3].reshape(n, n, 3)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    view = SceneView(server, SceneViewConfig(texture_hz=1e-3))  # one resend per 1000 s: every later one waits
    view.build(model, data)

    def sent(messages: list[dict]) -> int:
        return sum(m["type"] == "SceneNodeUpdateMessage" and m["name"].endswith("/texture") for m in messages)

    async def watch() -> list[int]:
        ws = await connect(server.get_port())
        await receive(ws, 0.5)
        counts = []
        for version, flush in ((10, True), (11, False), (12, False), (13, True)):
            texture[:5, :5] = version
            view.update(data, None, texture_version=version, flush=flush)
            counts.append(sent(await receive(ws, 0.3)))
        await ws.close()
        return counts

    try:
        counts = asyncio.run(watch())
    finally:
        server.stop()
    assert counts == [1, 0, 0, 1]  # a flush goes out, the next two changes wait, the next flush does not
    assert view._texture_version == 13
