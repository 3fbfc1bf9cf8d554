import json

import mujoco
import numpy as np
import pytest

from tract_core.sim.env import EnvConfig, WipeEnv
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
    ext, wrist = obs["pixels"]["external"], obs["pixels"]["wrist"]
    for im in (ext, wrist):
        assert im.shape == (64, 64, 3) and im.dtype == np.uint8
        assert im.std() > 10.0
    assert np.abs(ext.astype(int) - wrist.astype(int)).mean() > 10.0
    board = env.render_board()
    assert board.shape == (256, 256, 3)
    dark = board.mean(axis=2) < 100
    assert abs(dark.mean() - env.dirt.mask.mean()) < 0.02  # the board image shows the marker layer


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
