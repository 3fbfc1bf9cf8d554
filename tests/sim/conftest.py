import mujoco
import numpy as np
import pytest

from tract_core.sim.env import EnvConfig, WipeEnv, _set_weld_relpose
from tract_core.sim.scene import SceneConfig
from tract_core.spaces import R_REF


def tool_in_hand(env: WipeEnv) -> float:
    """Weld the tool level under the TCP (as a grasp would); returns the TCP height above the pad bottom."""
    m, d, ids = env.model, env.data, env.ids
    q = ids.tool_qpos
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, (d.site_xmat[ids.tcp_site].reshape(3, 3) @ R_REF.T).ravel())
    d.qpos[q + 3 : q + 7] = quat
    mujoco.mj_forward(m, d)
    d.qpos[q : q + 3] += d.site_xpos[ids.tcp_site] - d.site_xpos[ids.grasp_site]
    mujoco.mj_forward(m, d)
    _set_weld_relpose(m, d, ids)
    d.eq_active[ids.weld] = 1
    return float(d.site_xpos[ids.tcp_site, 2] - (d.geom_xpos[ids.pad_geom, 2] - env.config.scene.pad_half[2]))


def _pressed_env(
    surface: dict | None = None,
    depth: float = 0.015,
    xy=(0.55, 0.10),
    render: bool = False,
    scene: SceneConfig | None = None,
):
    """An env whose welded pad presses on the board at ``xy`` with the attractor ``depth`` below the top."""
    env = WipeEnv(EnvConfig(render=render, scene=scene or SceneConfig()))
    env.reset(seed=0)
    if surface is not None:
        from tract_core.sim.friction import apply_friction

        apply_friction(env.model, env.ids, env.config.scene, surface)
    h = tool_in_hand(env)
    top = env.config.scene.board_thickness
    z = top + h - depth
    info = {}
    for target in (top + h + 0.05, z):
        for _ in range(45):
            _, _, _, _, info = env.step(np.r_[xy, target, 0.0, 0.0, 0.0, 1.0])
    return env, z, info


@pytest.fixture
def pressed_env():
    return _pressed_env
