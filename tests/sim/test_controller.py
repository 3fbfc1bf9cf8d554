import mujoco
import numpy as np
import pytest

from tract_core.sim.controller import ImpedanceController
from tract_core.sim.scene import HOME_Q, TORQUE_LIMITS, SceneIds, build_model


@pytest.fixture(scope="module")
def model():
    return build_model()


def _setup(model):
    ids = SceneIds.of(model)
    data = mujoco.MjData(model)
    data.qpos[ids.arm_qpos] = HOME_Q
    mujoco.mj_forward(model, data)
    return ids, data, ImpedanceController(model, ids)


def _run(model, data, ctrl, steps):
    taus = []
    for _ in range(steps):
        mujoco.mj_step1(model, data)
        ctrl.apply(data)
        mujoco.mj_step2(model, data)
        taus.append(data.ctrl[:7].copy())
    return np.array(taus)


def _rot_err(R, R_d):
    return np.arccos(np.clip((np.trace(R_d.T @ R) - 1) / 2, -1, 1))


def test_tracks_target_pose(model):
    ids, data, ctrl = _setup(model)
    p0 = data.site_xpos[ids.tcp_site].copy()
    # 10 cm down, 10 cm sideways, and a 0.3 rad yaw about the world z axis
    yaw = 0.3
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    R_d = Rz @ data.site_xmat[ids.tcp_site].reshape(3, 3)
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, R_d.ravel())
    target = p0 + np.array([0.05, 0.10, -0.10])
    ctrl.set_target(target, q, 0.0)
    _run(model, data, ctrl, 2500)
    assert np.linalg.norm(data.site_xpos[ids.tcp_site] - target) < 2e-3
    assert _rot_err(data.site_xmat[ids.tcp_site].reshape(3, 3), R_d) < 0.01
    assert np.abs(data.qvel[ids.arm_dof]).max() < 0.01  # settled, not oscillating


def test_respects_torque_limits(model):
    ids, data, ctrl = _setup(model)
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, data.site_xmat[ids.tcp_site])
    ctrl.set_target(data.site_xpos[ids.tcp_site] + [0.0, 1.0, 0.0], q, 0.0)  # 1 m away: 1000 N demanded
    taus = _run(model, data, ctrl, 50)
    assert np.any(np.isclose(np.abs(taus), TORQUE_LIMITS))  # some joint is driven to its limit
    assert np.all(np.abs(taus) <= TORQUE_LIMITS + 1e-9)


def test_gravity_compensated_hold(model):
    ids, data, ctrl = _setup(model)
    p0 = data.site_xpos[ids.tcp_site].copy()
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, data.site_xmat[ids.tcp_site])
    ctrl.set_target(p0, q, 0.0)
    _run(model, data, ctrl, 1000)
    assert np.linalg.norm(data.site_xpos[ids.tcp_site] - p0) < 1e-3
