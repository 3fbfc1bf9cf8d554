"""The holder's lead-in (Benchmark v2): a visible 45° chamfer that slides a tool released off its slot in."""

import mujoco
import numpy as np
import pytest

from tract_core.sim.env import EnvConfig, WipeEnv
from tract_core.sim.scene import SceneConfig
from tract_core.spaces import rotvec_from_matrix

SC = SceneConfig()
RX, RY = SC.pad_half[0] + SC.holder_clearance, SC.pad_half[1] + SC.holder_clearance  # slot half sizes


@pytest.fixture(scope="module")
def env():
    e = WipeEnv(EnvConfig(render=False))
    yield e
    e.close()


def _lead_in_geoms(m: mujoco.MjModel) -> list[int]:
    return [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"lead_in{i}") for i in range(4)]


def test_lead_in_geometry(env):
    """Four visible, colliding, low-friction plates at 45°, each rising from its rail's inner top edge
    ``lead_in`` outward and ``lead_in`` up, facing into the slot, long enough to close the corners."""
    m, d = env.model, env.data
    env.reset(seed=0)  # fixed scene: holder at holder_center, yaw 0
    centre = np.array([*SC.holder_center, 0.0])
    top, w = SC.holder_rail_height, SC.lead_in
    plates = _lead_in_geoms(m)
    assert min(plates) >= 0
    sides = set()
    for g in plates:
        assert m.geom_bodyid[g] == env.ids.holder_body
        assert m.geom_group[g] == 1 and m.geom_rgba[g, 3] == 1.0  # drawn by every camera
        assert m.geom_contype[g] == 1 and m.geom_conaffinity[g] == 1
        assert m.geom_friction[g, 0] == pytest.approx(SC.holder_mu)
        R = d.geom_xmat[g].reshape(3, 3)
        n = R[:, 2]  # plate normal (its thin axis)
        assert n[2] == pytest.approx(np.sqrt(0.5), abs=1e-9)  # 45°
        face = d.geom_xpos[g] + m.geom_size[g, 2] * n  # a point of the upper (guide) face
        axis = int(np.argmax(np.abs(n[:2])))  # 0: an x-side plate, 1: a y-side plate
        sign = -np.sign(n[axis])  # the side of the slot the plate is on; it faces inward
        sides.add((axis, sign))
        r = (RX, RY)[axis]
        inner, outer = centre.copy(), centre.copy()
        inner[axis] += sign * r
        inner[2] = top
        outer[axis] += sign * (r + w)
        outer[2] = top + w
        for p in (inner, outer):  # the guide face passes through both edges of the chamfer
            assert (p - face) @ n == pytest.approx(0.0, abs=1e-9)
        assert abs((d.geom_xpos[g] - centre)[axis]) == pytest.approx(
            r + w / 2 + m.geom_size[g, 2] * np.sqrt(0.5)
        )
        along = 1 - axis  # runs past the slot corners to the outer edge of the other plates
        assert m.geom_size[g, along] == pytest.approx((RX, RY)[along] + w)
    assert sides == {(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)}


def _drop(env: WipeEnv, offset: tuple[float, float], gap: float = 0.01, seconds: float = 1.5):
    """Free the tool level, ``offset`` off its slot with its pad bottom ``gap`` above the chamfer under
    the pad's outer edge; hold the arm still (out of the way, at home) for ``seconds``."""
    _, info = env.reset(seed=0)
    m, d, ids = env.model, env.data, env.ids
    rest, yaw = env.holder_pose
    assert yaw == 0.0
    px, py, pz = SC.pad_half
    over = max(abs(offset[0]) + px - RX, abs(offset[1]) + py - RY)  # pad edge beyond the rail's inner edge
    assert over > 0.0  # the pad cannot drop straight in: it lands on the rail or the chamfer
    q = ids.tool_qpos
    d.qpos[q : q + 3] = (rest[0] + offset[0], rest[1] + offset[1], SC.holder_rail_height + over + gap + pz)
    d.qpos[q + 3 : q + 7] = (1.0, 0.0, 0.0, 0.0)
    d.qvel[ids.tool_dof : ids.tool_dof + 6] = 0.0
    d.eq_active[ids.weld] = 0
    mujoco.mj_forward(m, d)
    p = info["attractor_pose"]
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, p[3:])
    hold = np.r_[p[:3], rotvec_from_matrix(R.reshape(3, 3)), 0.0]
    for _ in range(round(seconds * env.config.tick_hz)):
        _, _, _, _, info = env.step(hold)
    assert not info["grasped"] and not info["diverged"]
    assert np.abs(d.qvel[ids.tool_dof : ids.tool_dof + 6]).max() < 0.01  # at rest
    return env.tool_rest_error()


@pytest.mark.parametrize(
    "offset",
    [
        (0.02, 0.0),
        (-0.02, 0.0),
        (0.0, 0.02),
        (0.03, 0.0),
    ],
    ids=["x+2cm", "x-2cm", "y+2cm", "x+3cm"],
)
def test_lead_in_seats_a_tool_dropped_off_its_slot(env, offset):
    xy, z, yaw = _drop(env, offset)
    assert xy < 0.015 and abs(z) < 0.005 and yaw < 0.15  # the success test's "resting in the slot"


def test_without_the_chamfer_the_tool_rests_on_the_rail():
    """Negative control: a 1 mm chamfer is no lead-in; the same drop leaves the tool on the rail."""
    env = WipeEnv(EnvConfig(render=False, scene=SceneConfig(lead_in=0.001)))
    try:
        xy, z, _ = _drop(env, (0.02, 0.0))
    finally:
        env.close()
    assert z > 0.005 and xy > 0.015
