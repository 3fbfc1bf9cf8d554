"""`WipeEnv`: the planar-wiping task as a gymnasium env (docs/architecture.md, "Environment contract").

One ``step`` is one 30 Hz tick: the 7-D action (absolute attractor pose + gripper, see
:mod:`tract_core.spaces`) is clamped to the workspace box and to a maximum step from the previous
attractor, then held for the tick's 33 or 34 physics steps of 1 ms (tick k ends at
round(1000 (k+1) / 30) ms, so ticks are exact on average), with the impedance controller running
every step. Cameras render at 60 Hz; each tick returns the latest frames.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from mink.lie import SO3

from tract_core.sim.camera import CameraRig
from tract_core.sim.controller import ImpedanceController, ImpedanceGains
from tract_core.sim.dirt import DirtConfig, DirtLayer
from tract_core.sim.friction import FrictionConfig, apply_friction, sample_friction
from tract_core.sim.oracle import OracleConfig, PhaseOracle, SimFacts
from tract_core.sim.scene import (
    BOARD_GEOMGROUP,
    HOLDER_FLOOR,
    HOME_Q,
    POLICY_GEOMGROUP,
    SceneConfig,
    SceneIds,
    build_model,
)
from tract_core.spaces import ACTION_DIM, STATE_DIM, matrix_from_rotvec, rotvec_from_matrix
from tract_core.task_graph import Phase
from tract_core.world import BENCHMARK, CAMERAS, SCENES

__all__ = ["BENCHMARK", "CAMERAS", "SCENES", "EnvConfig", "WipeEnv"]

_BAD = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL)
_log = logging.getLogger(__name__)
if mujoco.get_mju_user_warning() is None:  # log instead of writing MUJOCO_LOG.TXT into the cwd
    mujoco.set_mju_user_warning(lambda msg: _log.warning("mujoco: %s", msg))


@dataclass(frozen=True)
class EnvConfig:
    image_size: int = 64
    board_image_size: int = 256
    tick_hz: float = 30.0
    camera_hz: float = 60.0
    render: bool = True  # False: no policy images (physics-only benchmarking, headless labelling)
    cameras: tuple[str, ...] = CAMERAS  # the policy views rendered into obs["pixels"]
    time_limit: int = 1800  # ticks (60 s) before truncation
    workspace_lo: tuple[float, float, float] = (0.20, -0.50, 0.03)  # attractor box [m]
    workspace_hi: tuple[float, float, float] = (0.80, 0.50, 0.55)
    max_step_pos: float = 0.02  # [m per tick]  (0.6 m/s)
    max_step_rot: float = 0.10  # [rad per tick] (3 rad/s)
    holder_jitter: tuple[float, float, float] = (0.02, 0.02, 0.25)  # x, y [m], yaw [rad], ±; randomized scene
    tool_jitter: tuple[float, float, float] = (0.003, 0.003, 0.05)
    arm_jitter: float = 0.03  # [rad] on the home posture
    scene: SceneConfig = field(default_factory=SceneConfig)
    gains: ImpedanceGains = field(default_factory=ImpedanceGains)
    friction: FrictionConfig = field(default_factory=FrictionConfig)
    dirt: DirtConfig = field(default_factory=DirtConfig)
    oracle: OracleConfig = field(default_factory=OracleConfig)


class WipeEnv(gym.Env):
    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, config: EnvConfig | None = None) -> None:
        self.config = c = config or EnvConfig()
        self.model = build_model(c.scene)
        self.data = mujoco.MjData(self.model)
        self.ids = SceneIds.of(self.model)
        self.controller = ImpedanceController(self.model, self.ids, c.gains)
        self.dirt = DirtLayer(self.model, self.ids, c.scene, c.dirt)
        self.oracle = PhaseOracle(c.oracle)
        unknown = sorted(set(c.cameras) - set(CAMERAS))
        if unknown or not c.cameras:
            raise ValueError(f"cameras must be a non-empty subset of {CAMERAS}, got {c.cameras}")
        self._cams = {n: self.camera_id(n) for n in c.cameras}
        self._board_cam = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "board")
        self._rig: CameraRig | None = None
        self._uploaded = -1  # dirt version currently on the GPU
        s = c.image_size
        self.observation_space = gym.spaces.Dict(
            {
                "pixels": gym.spaces.Dict(
                    {n: gym.spaces.Box(0, 255, (s, s, 3), np.uint8) for n in c.cameras}
                ),
                "agent_pos": gym.spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float32),
            }
        )
        lo = np.r_[c.workspace_lo, -np.pi, -np.pi, -np.pi, 0.0]
        hi = np.r_[c.workspace_hi, np.pi, np.pi, np.pi, 1.0]
        self.action_space = gym.spaces.Box(lo.astype(np.float32), hi.astype(np.float32), (ACTION_DIM,))
        self._ms_per_tick = 1000.0 / c.tick_hz
        self._frames_per_tick = round(c.camera_hz / c.tick_hz)
        if abs(self._frames_per_tick * c.tick_hz - c.camera_hz) > 1e-9:
            raise ValueError("camera_hz must be a multiple of tick_hz")
        self._robot_bodies = frozenset(self.ids.robot_bodies.tolist())
        self._tool_geoms = np.flatnonzero(self.model.geom_bodyid == self.ids.tool_body)
        self._frames: dict[str, np.ndarray] = {}
        self.camera_frames: list[tuple[float, dict[str, np.ndarray]]] = []  # this tick's (t [s], frames)
        self._ext_force = np.zeros(3)
        self._pad_mu: float | None = None
        self.tick = 0
        self.friction: dict = {}
        self.scene_condition = "fixed"
        self._att_pos = np.zeros(3)
        self._att_R = np.eye(3)
        self._rest_z = 0.0
        self._rest_pose = np.zeros(7)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Options: ``friction`` (nominal | perturbed) and ``scene`` (fixed | randomized holder pose).

        Friction, placement, arm posture and dirt each draw from their own stream of the seed, so the
        same seed gives the same scene, posture and marker under either friction condition.
        """
        super().reset(seed=seed)
        c, m, d, ids = self.config, self.model, self.data, self.ids
        options = options or {}
        condition = options.get("friction", "nominal")
        scene = options.get("scene", "fixed")
        if scene not in SCENES:
            raise ValueError(f"scene must be one of {SCENES}, got {scene!r}")
        self.scene_condition = scene
        friction_rng, place_rng, arm_rng, dirt_rng = self.np_random.spawn(4)
        mujoco.mj_resetData(m, d)
        self.friction = sample_friction(condition, friction_rng, c.friction)
        apply_friction(m, ids, c.scene, self.friction)
        self._place_tool(place_rng, randomized=scene == "randomized")
        d.qpos[ids.arm_qpos] = HOME_Q + arm_rng.uniform(-c.arm_jitter, c.arm_jitter, 7)
        d.qpos[ids.finger_qpos] = 0.04
        d.eq_active[ids.weld] = 0
        mujoco.mj_forward(m, d)
        self._att_pos[:] = d.site_xpos[ids.tcp_site]
        self._att_R[:] = d.site_xmat[ids.tcp_site].reshape(3, 3)
        self.controller.set_target(self._att_pos, _quat(self._att_R), 0.0)
        self.dirt.reset(dirt_rng)
        self.oracle.reset()
        self.tick = 0
        self._frames = {}
        self.camera_frames = []
        if c.render:
            self._render_policy()
        facts = self._facts()  # before the observation: it refreshes the contact force the state reads
        obs = self._observation()
        info = self._info(facts, {}, diverged=False)
        return obs, info

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        c, m, d = self.config, self.model, self.data
        a = np.asarray(action, dtype=float)
        if a.shape != (ACTION_DIM,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {ACTION_DIM} finite numbers, got {a}")
        clamps = self._set_attractor(a)
        n = self._frames_per_tick
        t0, t1 = (round((self.tick + j) * self._ms_per_tick) for j in (0, 1))
        shots = {round((self.tick + j / n) * self._ms_per_tick) for j in range(1, n)} if c.render else set()
        self.camera_frames = []
        saturated = False
        bad_before = sum(d.warning[w].number for w in _BAD)
        ctrl = self.controller
        for k in range(t0 + 1, t1 + 1):  # k: sim time in ms after this physics step
            mujoco.mj_step1(m, d)
            ctrl.apply(d)
            mujoco.mj_step2(m, d)
            saturated |= ctrl.saturated
            if k in shots:
                self._render_policy()
        self.tick += 1
        clamps["torque"] = saturated
        # MuJoCo resets the state itself on a NaN/huge acceleration and counts a warning
        diverged = sum(d.warning[w].number for w in _BAD) > bad_before or not (
            np.all(np.isfinite(d.qpos)) and np.abs(d.qvel).max() < 50.0
        )
        if diverged:
            mujoco.mj_resetData(m, d)  # keep the data usable; the episode is over
            mujoco.mj_forward(m, d)
        self._update_grasp(a[6])
        facts = self._facts()
        self.dirt.wipe(d, facts.pad_force)
        self.oracle.update(facts)
        if c.render:
            self._render_policy()
        obs = self._observation()
        info = self._info(facts, clamps, diverged)
        truncated = self.tick >= c.time_limit
        return obs, 0.0, diverged, truncated, info

    def render_board(self, size: int | None = None) -> np.ndarray:
        """Top-down orthographic image of the board, for the wipe metric.

        The robot and the tool are hidden, as if the board were photographed with the tool lifted
        away: a failed trial can leave the pad lying on the board, and marker under it must still
        count as marker.
        """
        s = size or self.config.board_image_size
        rgba = self.model.geom_rgba[self._tool_geoms].copy()
        self.model.geom_rgba[self._tool_geoms, 3] = 0.0
        try:
            return self._rig_ready().render(self.data, self._board_cam, (s, s), BOARD_GEOMGROUP)
        finally:
            self.model.geom_rgba[self._tool_geoms] = rgba

    def render(self) -> np.ndarray:
        return self.render_board()

    def camera_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        if i < 0:
            raise KeyError(f"no camera {name!r}")
        return i

    def render_camera(self, name: str, size: int | None = None) -> np.ndarray:
        """One policy-style view (low-poly robot) of any model camera, outside the tick's frames."""
        s = size or self.config.image_size
        return self._rig_ready().render(self.data, self.camera_id(name), (s, s), POLICY_GEOMGROUP)

    def close(self) -> None:
        if self._rig is not None:
            self._rig.close()
            self._rig = None

    @property
    def dirt_version(self) -> int:
        """Bumped whenever the dirt texture changes (upload/redraw only then)."""
        return self.dirt.version

    # ------------------------------------------------------------------ internals
    def _place_tool(self, rng: np.random.Generator, randomized: bool) -> None:
        """The paper's fixed scene keeps the holder where it is; ``randomized`` moves and turns it."""
        c, m, d, ids = self.config, self.model, self.data, self.ids
        hx, hy, hyaw = c.holder_jitter if randomized else (0.0, 0.0, 0.0)
        base = np.array([*c.scene.holder_center, 0.0])
        holder = base + rng.uniform(-1, 1, 3) * (hx, hy, 0.0)
        yaw = rng.uniform(-hyaw, hyaw)
        m.body_pos[ids.holder_body] = holder
        m.body_quat[ids.holder_body] = _yaw_quat(yaw)
        tx, ty, tyaw = c.tool_jitter
        off = rng.uniform(-1, 1, 2) * (tx, ty)
        cy, sy = np.cos(yaw), np.sin(yaw)
        tool_xy = holder[:2] + np.array([[cy, -sy], [sy, cy]]) @ off
        self._rest_z = HOLDER_FLOOR + c.scene.pad_half[2]
        q = ids.tool_qpos
        d.qpos[q : q + 3] = (*tool_xy, self._rest_z)
        d.qpos[q + 3 : q + 7] = _yaw_quat(yaw + rng.uniform(-tyaw, tyaw))
        self._rest_pose[:3] = (*holder[:2], self._rest_z)
        self._rest_pose[3:] = _yaw_quat(yaw)

    def _set_attractor(self, a: np.ndarray) -> dict[str, bool]:
        c = self.config
        pos = a[:3]
        box = np.clip(pos, c.workspace_lo, c.workspace_hi)
        step = box - self._att_pos
        n = float(np.linalg.norm(step))
        clamps = {"workspace": bool(np.any(box != pos)), "step_pos": n > c.max_step_pos}
        if clamps["step_pos"]:
            step *= c.max_step_pos / n
        self._att_pos += step
        R = matrix_from_rotvec(a[3:6])
        rel = (SO3.from_matrix(self._att_R).inverse() @ SO3.from_matrix(R)).log()
        ang = float(np.linalg.norm(rel))
        clamps["step_rot"] = ang > c.max_step_rot
        if clamps["step_rot"]:
            R = self._att_R @ SO3.exp(rel * (c.max_step_rot / ang)).as_matrix()
        self._att_R[:] = R
        self.controller.set_target(self._att_pos, _quat(R), float(np.clip(a[6], 0.0, 1.0)))
        return clamps

    def _update_grasp(self, gripper: float) -> None:
        """Weld the tool to the hand when both fingers squeeze the handle; release when opened."""
        m, d, ids = self.model, self.data, self.ids
        if d.eq_active[ids.weld]:
            if gripper < 0.5:
                d.eq_active[ids.weld] = 0
            return
        if gripper < 0.5:
            return
        geoms = d.contact.geom[: d.ncon]
        touching = set()
        for g1, g2 in geoms:
            if ids.handle_geom in (g1, g2):
                other = g2 if g1 == ids.handle_geom else g1
                if other in ids.finger_geoms:
                    touching.add(int(m.geom_bodyid[other]))
        if len(touching) == 2:
            _set_weld_relpose(m, d, ids)
            d.eq_active[ids.weld] = 1

    def _contacts(self) -> tuple[float, float | None, np.ndarray]:
        """Pad normal force on the board/patches [N]; the sliding μ under the pad, Σ μ_i N_i / Σ N_i
        over those contacts (None without contact: a pad straddling a sticky spot gets a value
        between the spot's and the board's); and the external contact force on the robot (world)."""
        m, d, ids = self.model, self.data, self.ids
        pad_fn = pad_mu_fn = 0.0
        ext = np.zeros(3)
        f6 = np.zeros(6)
        board = {ids.board_geom, *ids.patch_geoms.tolist()}
        for i in range(d.ncon):
            con = d.contact[i]
            g1, g2 = int(con.geom[0]), int(con.geom[1])
            in1, in2 = self._on_robot_or_tool(g1), self._on_robot_or_tool(g2)
            if in1 == in2:
                continue  # internal (finger-handle, self-collision) or world-world
            mujoco.mj_contactForce(m, d, i, f6)
            f_world = con.frame.reshape(3, 3).T @ f6[:3]  # force of geom1 on geom2
            ext += f_world if in2 else -f_world
            if ids.pad_geom in (g1, g2) and (g1 in board or g2 in board):
                pad_fn += f6[0]
                pad_mu_fn += con.friction[0] * f6[0]
        return pad_fn, (pad_mu_fn / pad_fn if pad_fn > 0 else None), ext

    def _on_robot_or_tool(self, g: int) -> bool:
        """Robot geoms, plus the tool's while it is welded to the hand (then it is part of the robot)."""
        b = int(self.model.geom_bodyid[g])
        return b in self._robot_bodies or (
            b == self.ids.tool_body and bool(self.data.eq_active[self.ids.weld])
        )

    def _facts(self) -> SimFacts:
        d, ids, sc = self.data, self.ids, self.config.scene
        pad_fn, self._pad_mu, self._ext_force = self._contacts()
        g = ids.pad_geom
        R = d.geom_xmat[g].reshape(3, 3)
        px, py, pz = sc.pad_half
        corners = d.geom_xpos[g] + (R @ np.array([[px, px, -px, -px], [py, -py, py, -py], [-pz] * 4])).T
        pad_xy = d.geom_xpos[g, :2] - sc.board_center
        return SimFacts(
            tcp_to_grasp=float(np.linalg.norm(d.site_xpos[ids.tcp_site] - d.site_xpos[ids.grasp_site])),
            closing=self.controller.gripper > 0.5,
            grasped=bool(d.eq_active[ids.weld]),
            tool_lift=float(d.xpos[ids.tool_body, 2] - self._rest_z),
            pad_force=float(pad_fn),
            pad_height=float(corners[:, 2].min() - sc.board_thickness),
            pad_vz=float(d.qvel[ids.tool_dof + 2]),
            over_board=bool(np.all(np.abs(pad_xy) < sc.board_half + 0.02)),
            to_holder=float(np.linalg.norm(d.geom_xpos[g, :2] - self._rest_pose[:2])),
        )

    def _rig_ready(self) -> CameraRig:
        if self._rig is None:
            self._rig = CameraRig(self.model)
        if self._uploaded != self.dirt.version:
            self._rig.upload_texture(self.ids.dirt_tex)
            self._uploaded = self.dirt.version
        return self._rig

    def _render_policy(self) -> None:
        rig, s = self._rig_ready(), self.config.image_size
        self._frames = {
            n: rig.render(self.data, cam, (s, s), POLICY_GEOMGROUP) for n, cam in self._cams.items()
        }
        self.camera_frames.append((self.data.time, self._frames))

    def _observation(self) -> dict:
        d, ids = self.data, self.ids
        state = np.empty(STATE_DIM, dtype=np.float32)
        state[0:3] = d.site_xpos[ids.tcp_site]
        state[3:6] = rotvec_from_matrix(d.site_xmat[ids.tcp_site].reshape(3, 3))
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, d, mujoco.mjtObj.mjOBJ_SITE, ids.tcp_site, vel, 0)
        state[6:9] = vel[3:]
        state[9:12] = self._ext_force
        state[12] = d.qpos[ids.finger_qpos].sum()
        pixels = self._frames if self.config.render else {}
        return {"pixels": pixels, "agent_pos": state}

    def _info(self, facts: SimFacts, clamps: dict[str, bool], diverged: bool) -> dict:
        d, ids = self.data, self.ids
        ee = np.r_[d.site_xpos[ids.tcp_site], _quat(d.site_xmat[ids.tcp_site].reshape(3, 3))]
        return {
            "oracle_phase": int(self.oracle.phase),
            "dirt_remaining": self.dirt.remaining,
            "contact_force": facts.pad_force,
            "pad_mu": self._pad_mu,
            "grasped": facts.grasped,
            "clamps": clamps,
            "friction": self.friction,
            "scene": self.scene_condition,
            "attractor_pose": np.r_[self._att_pos, _quat(self._att_R)],
            "ee_pose": ee,
            "diverged": diverged,
            "tool_returned": self._tool_returned(facts),
            "tick": self.tick,
        }

    def tool_rest_error(self) -> tuple[float, float, float]:
        """(horizontal distance [m], height [m], |sin yaw error|) of the tool from its resting pose
        in the holder: privileged, for the success check and the trial report."""
        d, ids = self.data, self.ids
        off = d.xpos[ids.tool_body] - self._rest_pose[:3]
        yaw_err = abs(np.sin(_yaw(d.xquat[ids.tool_body]) - _yaw(self._rest_pose[3:])))
        return float(np.linalg.norm(off[:2])), float(off[2]), float(yaw_err)

    def _tool_returned(self, facts: SimFacts) -> bool:
        """Tool released and resting in the holder, hand clear above it, after the wiping phases (P5)."""
        d, ids = self.data, self.ids
        xy, z, yaw = self.tool_rest_error()
        return bool(
            self.oracle.phase == Phase.P5
            and not facts.grasped
            and xy < 0.015
            and abs(z) < 0.005
            and yaw < 0.15
            and d.site_xpos[ids.tcp_site, 2] > d.site_xpos[ids.grasp_site, 2] + 0.05
        )

    def pad_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation matrix) of the pad centre: privileged, for the scripted expert."""
        g = self.ids.pad_geom
        return self.data.geom_xpos[g].copy(), self.data.geom_xmat[g].reshape(3, 3).copy()

    @property
    def holder_pose(self) -> tuple[np.ndarray, float]:
        """(resting pad-centre position, yaw) of the tool in its holder: privileged, for the expert."""
        return self._rest_pose[:3].copy(), _yaw(self._rest_pose[3:])


def _set_weld_relpose(m: mujoco.MjModel, d: mujoco.MjData, ids: SceneIds) -> None:
    """Weld at the current relative pose (no jump): relpos = R₁ᵀ(p₂ − p₁), relquat = q₁⁻¹ q₂."""
    b1, b2 = ids.hand_body, ids.tool_body
    R1 = d.xmat[b1].reshape(3, 3)
    q1inv = np.empty(4)
    mujoco.mju_negQuat(q1inv, d.xquat[b1])
    rel = np.empty(4)
    mujoco.mju_mulQuat(rel, q1inv, d.xquat[b2])
    eq = m.eq_data[ids.weld]
    eq[0:3] = 0.0
    eq[3:6] = R1.T @ (d.xpos[b2] - d.xpos[b1])
    eq[6:10] = rel


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).reshape(-1))
    return q


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _yaw(q: np.ndarray) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
