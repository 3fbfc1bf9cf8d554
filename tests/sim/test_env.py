import json

import mujoco
import numpy as np
import pytest

from tract_core.sim.env import CAMERAS, EnvConfig, WipeEnv
from tract_core.spaces import ACTION_DIM, STATE_DIM, pose_to_action
from tract_core.task_graph import Phase
from tract_core.wipe_metric import marker_area

INFO_KEYS = {
    "oracle_phase",
    "dirt_remaining",
    "contact_force",
    "grasped",
    "clamps",
    "friction",
    "attractor_pose",
    "ee_pose",
    "diverged",
    "scene",
    "tool_returned",
    "tick",
}


@pytest.fixture(scope="module")
def env():
    e = WipeEnv(EnvConfig(time_limit=40))
    yield e
    e.close()


def _hold(info) -> np.ndarray:
    """The action that keeps the current attractor."""
    p = info["attractor_pose"]
    from mink.lie import SE3, SO3

    return pose_to_action(SE3.from_rotation_and_translation(SO3(p[3:]), p[:3]), 0.0)


def test_spaces_and_info(env):
    obs, info = env.reset(seed=0, options={"friction": "perturbed"})
    assert env.observation_space.contains(obs)
    assert obs["agent_pos"].shape == (STATE_DIM,) and obs["agent_pos"].dtype == np.float32
    assert env.action_space.shape == (ACTION_DIM,)
    assert set(info) >= INFO_KEYS
    assert info["oracle_phase"] == Phase.P0 and info["dirt_remaining"] == 1.0 and not info["grasped"]
    assert info["friction"]["condition"] == "perturbed" and json.dumps(info["friction"])
    assert info["scene"] == "fixed" and info["tick"] == 0 and not info["tool_returned"]
    assert set(obs["pixels"]) == set(CAMERAS) == {"external", "wrist", "overhead"}
    # state: TCP position/orientation agree with ee_pose; gripper open (2 x 4 cm)
    assert np.allclose(obs["agent_pos"][:3], info["ee_pose"][:3], atol=1e-6)
    assert obs["agent_pos"][12] == pytest.approx(0.08)
    obs, _, terminated, truncated, info = env.step(_hold(info))
    assert env.observation_space.contains(obs)
    assert set(info) >= INFO_KEYS and not terminated and not truncated


def test_reset_is_seeded(env):
    o1, i1 = env.reset(seed=5, options={"friction": "perturbed"})
    m1 = env.dirt.mask.copy()
    o2, i2 = env.reset(seed=5, options={"friction": "perturbed"})
    assert np.array_equal(o1["agent_pos"], o2["agent_pos"]) and i1["friction"] == i2["friction"]
    assert np.array_equal(m1, env.dirt.mask)
    assert np.array_equal(o1["pixels"]["external"], o2["pixels"]["external"])
    _, i3 = env.reset(seed=6, options={"friction": "perturbed"})
    assert i3["friction"] != i1["friction"] and not np.array_equal(m1, env.dirt.mask)


def test_tick_timing(env):
    _, info = env.reset(seed=0)
    a = _hold(info)
    steps = []
    for k in range(1, 31):
        t = env.data.time
        env.step(a)
        steps.append(round((env.data.time - t) / env.model.opt.timestep))
        assert env.data.time == pytest.approx(round(1000 * k / 30) / 1000)
    assert set(steps) == {33, 34} and sum(steps) == 1000  # 30 ticks = 1 s exactly
    assert len(env.camera_frames) == 2  # 60 Hz: a mid-tick and an end-of-tick frame


def test_clamps_reported(env):
    _, info = env.reset(seed=0)
    a = _hold(info)
    _, _, _, _, info = env.step(a)
    assert not any(info["clamps"].values())
    far = a.copy()
    far[:3] = (5.0, 0.0, -1.0)  # outside the box and far away
    _, _, _, _, info = env.step(far)
    c = env.config
    assert info["clamps"]["workspace"] and info["clamps"]["step_pos"]
    att = info["attractor_pose"][:3]
    assert np.all(att >= np.array(c.workspace_lo) - 1e-9) and np.all(att <= np.array(c.workspace_hi) + 1e-9)
    assert np.linalg.norm(att - a[:3]) == pytest.approx(c.max_step_pos)
    turn = a.copy()
    turn[3:6] = (0.0, 0.0, 1.0)  # 1 rad yaw in one tick
    _, _, _, _, info = env.step(turn)
    assert info["clamps"]["step_rot"]


def test_camera_images_are_informative(env):
    obs, _ = env.reset(seed=0)
    views = [obs["pixels"][n] for n in CAMERAS]
    for im in views:
        assert im.shape == (64, 64, 3) and im.dtype == np.uint8
        assert im.std() > 10.0
    for i, a in enumerate(views):  # three different views
        for b in views[i + 1 :]:
            assert np.abs(a.astype(int) - b.astype(int)).mean() > 10.0
    # the tick's overhead frame is the one render_camera draws at the same state
    assert np.array_equal(obs["pixels"]["overhead"], env.render_camera("overhead"))
    assert env.render_camera("overhead", 32).shape == (32, 32, 3)
    with pytest.raises(KeyError):
        env.camera_id("ceiling")
    board = env.render_board()
    assert board.shape == (256, 256, 3)
    dark = board.mean(axis=2) < 100
    assert abs(dark.mean() - env.dirt.mask.mean()) < 0.02  # the board image shows the marker layer


@pytest.mark.parametrize("cameras", [("overhead",), ("wrist", "external")])
def test_camera_subset_renders_only_those_views(env, cameras):
    full, _ = env.reset(seed=0)
    sub = WipeEnv(EnvConfig(cameras=cameras, time_limit=5))
    try:
        obs, info = sub.reset(seed=0)
        assert set(obs["pixels"]) == set(cameras) == set(sub.observation_space["pixels"].spaces)
        assert sub.observation_space.contains(obs)
        for n in cameras:  # the same views as the full env's at the same state
            assert np.array_equal(obs["pixels"][n], full["pixels"][n])
        obs, _, _, _, _ = sub.step(_hold(info))
        assert set(obs["pixels"]) == set(cameras)
        assert len(sub.camera_frames) == 2 and all(set(f) == set(cameras) for _, f in sub.camera_frames)
    finally:
        sub.close()


@pytest.mark.parametrize("cameras", [(), ("ceiling",), ("board",), ("overhead", "top")])
def test_unknown_cameras_are_refused(cameras):
    with pytest.raises(ValueError, match="cameras"):
        WipeEnv(EnvConfig(cameras=cameras))


def _holder(env: WipeEnv) -> tuple[np.ndarray, float]:
    """(position, yaw) of the holder body as the model has it."""
    b = env.ids.holder_body
    w, _, _, z = env.model.body_quat[b]
    return env.model.body_pos[b].copy(), float(2 * np.arctan2(z, w))


def _tool(env: WipeEnv) -> tuple[np.ndarray, float]:
    q = env.ids.tool_qpos
    w, _, _, z = env.data.qpos[q + 3 : q + 7]
    return env.data.qpos[q : q + 3].copy(), float(2 * np.arctan2(z, w))


def _tool_in_holder_frame(env: WipeEnv) -> tuple[np.ndarray, float]:
    (hp, hyaw), (tp, tyaw) = _holder(env), _tool(env)
    c, s = np.cos(hyaw), np.sin(hyaw)
    return np.array([[c, s], [-s, c]]) @ (tp[:2] - hp[:2]), tyaw - hyaw


def test_fixed_scene_keeps_the_holder_in_place(env):
    """The paper's fixed scene: the holder never moves; only the tool sits a little differently in it."""
    c = env.config
    centre = np.array([*c.scene.holder_center, 0.0])
    env.reset(seed=0, options={"scene": "randomized"})  # a moved holder must not stay moved
    assert not np.array_equal(_holder(env)[0], centre)
    tools = []
    for seed in range(5):
        _, info = env.reset(seed=seed, options={"scene": "fixed"})
        assert info["scene"] == "fixed"
        pos, yaw = _holder(env)
        assert np.array_equal(pos, centre) and yaw == 0.0
        assert np.array_equal(env.model.body_quat[env.ids.holder_body], [1.0, 0.0, 0.0, 0.0])
        assert np.array_equal(env.data.xpos[env.ids.holder_body], centre)
        rest, rest_yaw = env.holder_pose
        assert np.array_equal(rest[:2], centre[:2]) and rest_yaw == 0.0
        off, tyaw = _tool_in_holder_frame(env)
        tx, ty, tyaw_max = c.tool_jitter
        assert abs(off[0]) <= tx and abs(off[1]) <= ty and abs(tyaw) <= tyaw_max + 1e-9
        tools.append(_tool(env)[0])
    assert np.ptp(np.array(tools)[:, :2], axis=0).min() > 1e-4  # the tool pose still varies
    _, info = env.reset(seed=0)
    assert info["scene"] == "fixed" and np.array_equal(_holder(env)[0], centre)  # the default


def test_randomized_scene_jitters_the_holder(env):
    c = env.config
    hx, hy, hyaw = c.holder_jitter
    centre = np.array(c.scene.holder_center)
    poses = []
    for seed in range(12):
        _, info = env.reset(seed=seed, options={"scene": "randomized"})
        assert info["scene"] == "randomized"
        pos, yaw = _holder(env)
        assert abs(pos[0] - centre[0]) <= hx and abs(pos[1] - centre[1]) <= hy and pos[2] == 0.0
        assert abs(yaw) <= hyaw + 1e-9
        rest, rest_yaw = env.holder_pose  # the expert's target follows the holder
        assert np.allclose(rest[:2], pos[:2]) and rest_yaw == pytest.approx(yaw)
        off, tyaw = _tool_in_holder_frame(env)  # the tool sits in the moved holder
        assert abs(off[0]) <= c.tool_jitter[0] + 1e-9 and abs(off[1]) <= c.tool_jitter[1] + 1e-9
        assert abs(tyaw) <= c.tool_jitter[2] + 1e-9
        poses.append([*pos[:2], yaw])
    p = np.array(poses)
    # spread over the jitter box, not a fixed offset
    assert np.ptp(p[:, 0]) > hx and np.ptp(p[:, 1]) > hy and np.ptp(p[:, 2]) > hyaw
    env.reset(seed=3, options={"scene": "randomized"})
    assert np.array_equal(_holder(env)[0][:2], p[3, :2]) and _holder(env)[1] == p[3, 2]  # seeded


def test_unknown_scene_is_refused(env):
    with pytest.raises(ValueError, match="scene"):
        env.reset(seed=0, options={"scene": "moving"})


@pytest.mark.parametrize("scene", ["fixed", "randomized"])
def test_friction_has_its_own_stream(env, scene):
    """Same seed: same holder, tool pose, arm posture and marker under nominal and perturbed friction."""
    states = {}
    for friction in ("nominal", "perturbed"):
        obs, info = env.reset(seed=7, options={"friction": friction, "scene": scene})
        states[friction] = {
            "friction": info["friction"],
            "holder": [*_holder(env)[0].tolist(), _holder(env)[1]],
            "tool": env.data.qpos[env.ids.tool_qpos : env.ids.tool_qpos + 7].copy(),
            "arm": env.data.qpos[env.ids.arm_qpos].copy(),
            "dirt": env.dirt.mask.copy(),
            "state": obs["agent_pos"].copy(),
        }
    a, b = states["nominal"], states["perturbed"]
    assert a["friction"] != b["friction"] and len(a["friction"]["patches"]) == 1
    assert a["holder"] == b["holder"]
    for k in ("tool", "arm", "dirt", "state"):
        assert np.array_equal(a[k], b[k]), k
    env.reset(seed=8, options={"friction": "nominal", "scene": scene})  # and the seed does matter
    assert not np.array_equal(env.data.qpos[env.ids.arm_qpos], a["arm"])
    assert not np.array_equal(env.dirt.mask, a["dirt"])


def test_bad_action_and_divergence(env):
    _, info = env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(np.full(ACTION_DIM, np.nan))
    env.data.qvel[:] = 1e4
    _, _, terminated, _, info = env.step(_hold(info))
    assert info["diverged"] and terminated


def test_time_limit_truncates(env):
    _, info = env.reset(seed=0)
    a = _hold(info)
    for _ in range(39):
        assert not env.step(a)[3]
    assert env.step(a)[3]


def test_board_image_hides_the_tool(env):
    """A pad left lying on the board must not hide marker from the wipe metric."""
    env.reset(seed=0)
    before = marker_area(env.render_board())
    adr = env.model.jnt_qposadr[env.model.body_jntadr[env.ids.tool_body]]
    env.data.qpos[adr : adr + 3] = [*env.config.scene.board_center, 0.03]
    mujoco.mj_forward(env.model, env.data)
    assert marker_area(env.render_board()) == before


def test_reset_forgets_the_last_episode(pressed_env):
    """The first observation is a function of the seed alone: the contact force in the state (9:12)
    is the new scene's, not the one the last episode ended with."""
    env, _, info = pressed_env()
    assert info["contact_force"] > 1.0  # the episode ends with the pad pressed on the board
    fresh = WipeEnv(EnvConfig(render=False))
    try:
        o_fresh, _ = fresh.reset(seed=7)
        o_reused, _ = env.reset(seed=7)
        assert np.array_equal(o_reused["agent_pos"], o_fresh["agent_pos"])
        assert np.all(o_fresh["agent_pos"][9:12] == 0.0)
    finally:
        fresh.close()
        env.close()
