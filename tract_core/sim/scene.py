"""The wiping scene: Franka Panda + hand (gymnasium-robotics MJCF) on a table, a tool in a holder, a board.

World frame = robot base frame (the Panda's link0 sits at the origin on the table top, z = 0).
Geom groups split what each renderer draws:

    0  full Panda visual meshes (~134k triangles): browser dashboard only
    1  scene visuals (table, board, holder, tool): every renderer
    2  finger meshes (low-poly): every robot view
    3  Panda link collision meshes (~2.4k triangles): the policy cameras' low-poly robot
    4  friction patches: never drawn (unmodeled contact dynamics are invisible)
    5  finger collision capsules: never drawn (their ~24k triangles cost ~8 ms per software-rendered view)
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass

import mujoco
import numpy as np

# Located, not imported: importing gymnasium_robotics registers its envs and prints a warning.
FRANKA_DIR = os.path.join(
    importlib.util.find_spec("gymnasium_robotics").submodule_search_locations[0],
    "envs",
    "assets",
    "kitchen_franka",
    "franka_assets",
)

ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # Franka datasheet [N m]
# Low joint damping/armature: the servo damping of the source model (100 / 10) would swamp torque control.
ARM_DAMPING = np.array([1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5])
ARM_ARMATURE = 0.1  # reflected rotor inertia [kg m^2]
HOME_Q = np.array([0.0, -0.187, 0.0, -2.094, 0.0, 0.337, 0.0])  # TCP pointing down at (0.5, 0, 0.40)
FINGER_OPEN = 0.04  # per-finger travel [m]

HOLDER_FLOOR = 0.004  # top of the holder's floor plate [m]: the tool rests on it

POLICY_GEOMGROUP = (0, 1, 1, 1, 0, 0)
BOARD_GEOMGROUP = (0, 1, 0, 0, 0, 0)
DASHBOARD_GEOMGROUP = (1, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class SceneConfig:
    """Dimensions [m]. The tool body frame sits at the pad centre; the handle stands on the pad."""

    board_center: tuple[float, float] = (0.55, 0.10)
    board_half: float = 0.15  # square board, 30 x 30 cm
    board_thickness: float = 0.012  # board top at z = 0.012
    dirt_texels: int = 256  # square marker-layer texture (1.17 mm per texel)
    pad_half: tuple[float, float, float] = (0.05, 0.035, 0.01)  # 10 x 7 cm pad, 2 cm thick
    handle_half: tuple[float, float, float] = (0.012, 0.02, 0.04)  # 2.4 cm across the fingers, 8 cm tall
    grasp_below_top: float = 0.02  # TCP depth below the handle top at grasp (fingertips clear the pad)
    holder_center: tuple[float, float] = (0.40, -0.30)
    holder_clearance: float = 0.006
    holder_rail_height: float = 0.016  # rail top above the table
    lead_in: float = 0.03  # 45° chamfer above the rails: horizontal (= vertical) extent [m]
    holder_mu: float = 0.1  # PTFE-lined dock (floor, rails, guides): a tool landing on them slides in
    overhead_height: float = 1.0  # overhead board camera above the table [m]
    overhead_margin: float = 0.01  # field of view past the board edge [m]
    n_patches: int = 4
    patch_max_half: float = 0.04  # compiled patch size; the friction model shrinks them per episode
    # Spot top above the board top [m]. 0 in the benchmark: flush, a spot carries about half of the
    # pad's load whatever it covers. > 0 only for `tract bench contact --spot-raise`, a diagnostic
    # world: 0.3 mm up, a spot carries about three quarters of it (still whatever it covers).
    patch_raise: float = 0.0
    offscreen: int = 256  # offscreen framebuffer edge [px], >= every render size


def _scene_xml(c: SceneConfig) -> str:
    bx, by = c.board_center
    hb, tb = c.board_half, c.board_thickness
    px, py, pz = c.pad_half
    hx, hy, hz = c.handle_half
    rx, ry = px + c.holder_clearance, py + c.holder_clearance
    rail_top = c.holder_rail_height
    rail_h, rail_z = (rail_top - HOLDER_FLOOR) / 2, (rail_top + HOLDER_FLOOR) / 2
    reach = c.board_half + c.overhead_margin
    overhead_fovy = np.degrees(2 * np.arctan(reach / (c.overhead_height - tb)))
    patches = "\n".join(
        f'<geom name="patch{i}" type="box" size="{c.patch_max_half} {c.patch_max_half} 0.003" '
        f'pos="{bx} {by} {tb - 0.003 + c.patch_raise}" group="4" rgba="0 0 0 0" contype="1" conaffinity="1"/>'
        for i in range(c.n_patches)
    )
    return f"""
<mujoco model="tract_wipe">
  <include file="{FRANKA_DIR}/assets.xml"/>
  <option timestep="0.001" integrator="implicitfast" impratio="100" cone="elliptic"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{c.offscreen}" offheight="{c.offscreen}"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <asset>
    <texture name="dirt" type="2d" builtin="flat" rgb1="0.96 0.96 0.94" width="{c.dirt_texels}"
             height="{c.dirt_texels}"/>
    <material name="board" texture="dirt"/>
    <material name="table" rgba="0.55 0.42 0.30 1"/>
  </asset>
  <default>
    <default class="scene">
      <geom group="1" contype="1" conaffinity="1" condim="3" friction="0.5 0.005 0.0001"/>
      <default class="holder">
        <geom type="box" rgba=".2 .2 .25 1" friction="{c.holder_mu} 0.005 0.0001"/>
      </default>
    </default>
  </default>
  <worldbody>
    <light directional="true" pos="0.5 0 2" dir="0 0 -1" diffuse="0.5 0.5 0.5"/>
    <geom name="table" class="scene" type="box" size="0.7 0.8 0.025" pos="0.35 0 -0.025" material="table"/>
    <body name="base">
      <include file="{FRANKA_DIR}/chain.xml"/>
    </body>
    <body name="board" pos="{bx} {by} 0">
      <geom name="board" class="scene" type="box" size="{hb} {hb} {tb / 2}" pos="0 0 {tb / 2}"
            material="board"/>
    </body>
    {patches}
    <body name="holder" pos="{c.holder_center[0]} {c.holder_center[1]} 0" childclass="holder">
      <geom size="{rx + 0.01} {ry + 0.01} {HOLDER_FLOOR / 2}" pos="0 0 {HOLDER_FLOOR / 2}"/>
      <geom size="0.005 {ry + 0.01} {rail_h}" pos="{rx + 0.005} 0 {rail_z}"/>
      <geom size="0.005 {ry + 0.01} {rail_h}" pos="{-rx - 0.005} 0 {rail_z}"/>
      <geom size="{rx} 0.005 {rail_h}" pos="0 {ry + 0.005} {rail_z}"/>
      <geom size="{rx} 0.005 {rail_h}" pos="0 {-ry - 0.005} {rail_z}"/>
      {_lead_in(rx, ry, rail_top, c.lead_in)}
    </body>
    <body name="tool" pos="{c.holder_center[0]} {c.holder_center[1]} {HOLDER_FLOOR + pz}">
      <freejoint name="tool"/>
      <geom name="pad" class="scene" type="box" size="{px} {py} {pz}" mass="0.15" rgba="0.15 0.35 0.75 1"
            friction="0.1 0.005 0.0001"/>
      <geom name="handle" class="scene" type="box" size="{hx} {hy} {hz}" pos="0 0 {pz + hz}" mass="0.05"
            rgba="0.85 0.55 0.1 1" friction="1.5 0.005 0.0001"/>
      <site name="grasp" pos="0 0 {pz + 2 * hz - c.grasp_below_top}" size="0.005"/>
      <site name="pad_bottom" pos="0 0 {-pz}" size="0.005"/>
    </body>
    <body name="workspace" pos="0.42 -0.05 0.12"/>
    <camera name="external" pos="1.05 -0.30 0.60" mode="targetbody" target="workspace" fovy="58"/>
    <camera name="board" pos="{bx} {by} 0.8" projection="orthographic" fovy="{2 * hb}"/>
    <camera name="overhead" pos="{bx} {by} {c.overhead_height}" fovy="{overhead_fovy:.4f}"/>
  </worldbody>
  <equality>
    <!-- stiff: with the default solref 0.02 / torquescale 1 the tool twisted 0.5 rad in the hand -->
    <weld name="grasp" body1="panda0_link7" body2="tool" active="false" solref="0.005 1" torquescale="10"/>
  </equality>
  <actuator>
    {"".join(_motor(j, t) for j, t in zip(ARM_JOINTS, TORQUE_LIMITS, strict=True))}
    {"".join(_finger(j) for j in FINGER_JOINTS)}
  </actuator>
</mujoco>
"""


def _lead_in(rx: float, ry: float, top: float, width: float) -> str:
    """Four 45° guide plates from the rails' inner top edges outward and up by ``width``.

    A tool released up to ``width`` + clearance off its slot lands on a plate and slides in:
    tan 45° = 1 beats the dock's μ (the floor's too, so the tool does not wedge between a plate and
    the floor). Each plate's inner face passes through its rail's inner top edge; the plates run
    past the corners so that the funnel is closed.
    """
    h = 0.002  # plate half thickness
    s = width / np.sqrt(2.0)  # half length along the slope
    out = width / 2 + h / np.sqrt(2.0)  # plate centre beyond the inner edge
    z = top + width / 2 - h / np.sqrt(2.0)
    plates = []
    for sign in (1, -1):
        plates.append((f"{sign * (rx + out)} 0 {z}", f"{s} {ry + width} {h}", f"{-sign} 0 1"))
        plates.append((f"0 {sign * (ry + out)} {z}", f"{rx + width} {s} {h}", f"0 {-sign} 1"))
    return "\n".join(
        f'<geom name="lead_in{i}" pos="{pos}" size="{size}" zaxis="{zaxis}" rgba=".55 .58 .62 1"/>'
        for i, (pos, size, zaxis) in enumerate(plates)
    )


def _motor(joint: str, limit: float) -> str:
    return f'<motor name="{joint[6:]}" joint="{joint}" ctrlrange="{-limit} {limit}" ctrllimited="true"/>'


def _finger(joint: str) -> str:
    return (
        f'<position name="{joint[6:]}" joint="{joint}" kp="500" forcerange="-70 70" '
        f'ctrlrange="0 {FINGER_OPEN}" ctrllimited="true" forcelimited="true"/>'
    )


def build_spec(config: SceneConfig | None = None) -> mujoco.MjSpec:
    """Parse the scene and retarget the Panda: absolute mesh paths, torque-control damping, wrist camera."""
    spec = mujoco.MjSpec.from_string(_scene_xml(config or SceneConfig()))
    for mesh in spec.meshes:  # the included assets.xml sets a meshdir relative to its own folder
        mesh.file = os.path.join(FRANKA_DIR, "meshes", os.path.relpath(mesh.file, FRANKA_DIR))
    for name, damping in zip(ARM_JOINTS, ARM_DAMPING, strict=True):
        joint = spec.joint(name)
        joint.damping = [float(damping), 0.0, 0.0]
        joint.armature = ARM_ARMATURE
    for finger in ("panda0_leftfinger", "panda0_rightfinger"):
        for geom in spec.body(finger).geoms:
            geom.group = 2 if geom.type == mujoco.mjtGeom.mjGEOM_MESH else 5
    # Wrist camera on the hand, offset across the finger axis (so the fingers do not block it), looking
    # past the fingertips along the approach axis (+z of link7).
    side = np.array([np.sqrt(0.5), -np.sqrt(0.5), 0.0])  # TCP-site x axis in the link7 frame
    pos = 0.085 * side + np.array([0.0, 0.0, 0.10])
    spec.body("panda0_link7").add_camera(
        name="wrist", pos=pos, quat=_look_at(pos, np.array([0.0, 0.0, 0.32]), side), fovy=70
    )
    return spec


def _look_at(pos: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Quaternion (wxyz) of a MuJoCo camera at ``pos`` looking at ``target`` (cameras look along -z)."""
    z = pos - target
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, R.ravel())
    return q


def build_model(config: SceneConfig | None = None) -> mujoco.MjModel:
    return build_spec(config).compile()


@dataclass(frozen=True)
class SceneIds:
    """Integer ids and addresses the env, controller and oracle index with."""

    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    finger_qpos: np.ndarray
    tcp_site: int
    grasp_site: int
    hand_body: int
    tool_body: int
    tool_qpos: int
    tool_dof: int
    holder_body: int
    board_geom: int
    pad_geom: int
    handle_geom: int
    patch_geoms: np.ndarray
    finger_geoms: np.ndarray
    robot_bodies: np.ndarray
    weld: int
    dirt_tex: int

    @classmethod
    def of(cls, m: mujoco.MjModel) -> SceneIds:
        def idx(kind: mujoco.mjtObj, name: str) -> int:
            i = mujoco.mj_name2id(m, kind, name)
            if i < 0:
                raise KeyError(name)
            return i

        J, B, G = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_GEOM
        arm = [idx(J, n) for n in ARM_JOINTS]
        fingers = [idx(J, n) for n in FINGER_JOINTS]
        finger_bodies = {m.jnt_bodyid[j] for j in fingers}
        tool_joint = idx(J, "tool")
        base = idx(B, "base")
        robot = [b for b in range(m.nbody) if _descends(m, b, base)]
        return cls(
            arm_qpos=m.jnt_qposadr[arm].copy(),
            arm_dof=m.jnt_dofadr[arm].copy(),
            finger_qpos=m.jnt_qposadr[fingers].copy(),
            tcp_site=idx(mujoco.mjtObj.mjOBJ_SITE, "end_effector"),
            grasp_site=idx(mujoco.mjtObj.mjOBJ_SITE, "grasp"),
            hand_body=idx(B, "panda0_link7"),
            tool_body=idx(B, "tool"),
            tool_qpos=int(m.jnt_qposadr[tool_joint]),
            tool_dof=int(m.jnt_dofadr[tool_joint]),
            holder_body=idx(B, "holder"),
            board_geom=idx(G, "board"),
            pad_geom=idx(G, "pad"),
            handle_geom=idx(G, "handle"),
            patch_geoms=np.array([idx(G, f"patch{i}") for i in range(_count(m, "patch"))]),
            finger_geoms=np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] in finger_bodies]),
            robot_bodies=np.array(robot),
            weld=idx(mujoco.mjtObj.mjOBJ_EQUALITY, "grasp"),
            dirt_tex=idx(mujoco.mjtObj.mjOBJ_TEXTURE, "dirt"),
        )


def _descends(m: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = m.body_parentid[body]
    return False


def _count(m: mujoco.MjModel, prefix: str) -> int:
    n = 0
    while mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{prefix}{n}") >= 0:
        n += 1
    return n
