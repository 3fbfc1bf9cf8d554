"""Scripted expert: completes the wiping sequence by commanding the attractor, labelling each tick.

It is privileged (reads the tool pose, the contact force and the dirt mask from the simulator) and
varies what a human demonstrator would: approach speeds, column jitter and overshoot, wiping speed,
pressing depth and pauses. The stroke plan itself is the same every time (:meth:`ScriptedExpert.plan`):
a person who wipes a board many times settles on one routine, and a deterministic plan is what an
L1-trained chunk policy can imitate (two equally likely plans average into a stroke that wipes
neither; docs/results.md, "Benchmark v2"). Wiping is compliant: the attractor sits
``press_depth`` below the board top, so the pad presses with F_n ≈ K·depth (10-15 N at
K = 1000 N/m, plus the tool's weight).
After each wipe it lifts off, steps back so that the overhead camera sees the whole board, and
inspects: if that view shows more than ``rework_ink_cm2`` of marker it re-wipes the box of the
inked pixels (the registered P4 -> P2 edge), at most ``max_rework`` times, then returns the tool.
The decision reads only the overhead policy view (:mod:`tract_core.sim.inspection`), never the
dirt mask, so a policy that sees the same pixels can learn it.

Motions are minimum-jerk interpolations s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ between attractor poses, with
orientation interpolated on SO(3) as R₀ Exp(s Log(R₀ᵀ R₁)).
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass, replace

import numpy as np
from mink.lie import SO3

from tract_core.data.episode import Episode
from tract_core.sim.env import BENCHMARK, EnvConfig, WipeEnv
from tract_core.sim.inspection import InkReading, read_ink
from tract_core.spaces import R_REF, rotvec_from_matrix
from tract_core.task_graph import WIPING_GRAPH, Phase
from tract_core.wipe_metric import wipe_completion

Pose = tuple[np.ndarray, np.ndarray]  # (position, rotation matrix) of the attractor
_UP = np.array([0.0, 0.0, 1.0])
Step = tuple[np.ndarray, Phase]


@dataclass(frozen=True)
class ExpertConfig:
    """Demonstrator parameters; each range is drawn per episode (uniform).

    Strokes are driven like a person teleoperating a compliant arm: the attractor is held a bounded
    ``lead`` ahead of the pad along the stroke (not moved open loop along a timed path), so the pad
    slides at v ≈ (K·lead − μ F_n) / D. At K = 1000 N/m, D = 100 N s/m, μ = 0.3 and F_n ≈ 15-20 N a
    lead of 1.2-1.5 cm gives 12-15 N of spring against 4.5-6 N of friction: 6-10 cm/s, an ordinary
    wiping speed. When the pad stops (speed along the stroke below ``stuck_speed`` for
    ``stuck_ticks``) while the target is still ahead, the lead grows by ``push_rate`` up to
    ``push_max`` more, and relaxes with ``push_relax`` once the pad moves again: pushing harder when
    the pad sticks.
    """

    speed: tuple[float, float] = (0.18, 0.28)  # free-space [m/s]
    approach_speed: tuple[float, float] = (0.05, 0.08)  # final grasp / contact descent [m/s]
    lead: tuple[float, float] = (0.012, 0.015)  # attractor ahead of the pad in a stroke [m]
    lead_ramp: float = 0.15  # [s] from no lead to the full lead at a stroke's start
    stuck_speed: float = 0.03  # [m/s] pad speed along the stroke below which it counts as stuck
    stuck_ticks: int = 3
    push_rate: float = 0.06  # [m/s] growth of the extra lead while stopped
    push_max: float = 0.02  # [m] extra lead at most
    push_relax: float = 0.3  # [s] time constant of the extra lead's decay once moving
    stroke_tol: float = 0.008  # [m] pad within this of a waypoint ends the stroke
    stroke_timeout: float = 6.0  # [s] per stroke
    turn_rate: float = 1.2  # [rad/s]
    press_depth: tuple[float, float] = (0.010, 0.015)  # attractor below the board top [m]
    column_overlap: float = 0.25  # least overlap of neighbouring columns, as a fraction of the pad width
    column_jitter: float = 0.008  # [m]
    edge_margin: float = 0.02  # [m] the outer columns' pad edges overhang the region's x edges (v3: 0)
    overshoot: tuple[float, float] = (0.0, 0.015)  # stroke ends past the dirt region [m]
    yaw_noise: float = 0.08  # pad yaw on the board [rad]
    hover: float = 0.06  # pad height above the board before the contact descent [m]
    liftoff: float = 0.05  # [m] straight up off the board before stepping back to inspect
    inspect_back: float = 0.10  # pad centre this far in front of the board's near (-x) edge [m]
    inspect_height: tuple[float, float] = (0.15, 0.20)  # pad above the board top when inspecting [m]
    inspect_side: float = 0.03  # ± y jitter of the inspection pose [m]
    inspect_pause: tuple[float, float] = (0.3, 0.6)  # [s]
    lift: float = 0.12  # tool lift out of the holder [m]
    pregrasp: float = 0.10  # [m]
    contact_force: float = 3.0  # [N] contact established
    rework_ink_cm2: float = 1.0  # visible ink in the overhead view that triggers a re-wipe [cm²]
    max_rework: int = 2
    grasp_timeout: float = 1.5  # [s]
    release_offset: float = 0.0  # [m] release this far off the slot, in a random direction (holder check)


class ScriptedExpert:
    """``act(info)`` returns (action, phase) each tick, or None once the sequence is finished."""

    def __init__(self, env: WipeEnv, rng: np.random.Generator, config: ExpertConfig | None = None) -> None:
        self.env = env
        self.rng = rng
        self.config = config or ExpertConfig()
        self.dt = 1.0 / env.config.tick_hz
        self.info: dict = {}
        self.inspections: list[InkReading] = []  # what each inspection saw
        self.pushes: list[float] = []  # extra lead of every stroke tick [m]
        self.rework_count = 0
        self.grasp_ok = False
        self.finished = False
        self._gripper = 0.0
        self._pose: Pose = (np.zeros(3), np.eye(3))
        self._script: Generator[Step, None, None] | None = None

    def act(self, info: dict) -> Step | None:
        self.info = info
        if self._script is None:
            p = info["attractor_pose"]
            self._pose = (p[:3].copy(), _mat(p[3:]))
            self._script = self._run()
        try:
            return next(self._script)
        except StopIteration:
            self.finished = True
            return None

    # ------------------------------------------------------------------ the sequence
    def _run(self) -> Generator[Step, None, None]:
        c, env = self.config, self.env
        u = self.rng.uniform
        d, ids = env.data, env.ids
        # P0: reach the tool (grasp yaw folded into [-π/2, π/2]: the handle is symmetric)
        tool_yaw = _wrap_half(_yaw_of(d.xmat[ids.tool_body].reshape(3, 3)))
        R_grasp = _rz(tool_yaw) @ R_REF
        grasp = d.site_xpos[ids.grasp_site].copy()
        yield from self._move((grasp + _UP * c.pregrasp, R_grasp), u(*c.speed), Phase.P0)
        yield from self._move((grasp, R_grasp), u(*c.approach_speed), Phase.P0)
        yield from self._hold(u(0.15, 0.3), Phase.P0)
        # P1: grasp and lift
        self._gripper = 1.0
        for _ in range(round(c.grasp_timeout / self.dt)):
            yield self._action(), Phase.P1
            if self.info["grasped"]:
                break
        self.grasp_ok = bool(self.info["grasped"])
        if not self.grasp_ok:
            return
        yield from self._hold(0.15, Phase.P1)
        yield from self._move((grasp + _UP * c.lift, R_grasp), u(*c.speed), Phase.P1)
        pad_in_tcp = self._pad_in_tcp()
        # P2/P3/P4, with re-wipes over what remains
        h = env.config.dirt.region_half
        bx, by = env.config.scene.board_center
        region = np.array([bx - h, by - h, bx + h, by + h])
        while True:
            yield from self._wipe(region, pad_in_tcp)
            seen = read_ink(env.render_camera("overhead"), env.config.scene)
            self.inspections.append(seen)
            if seen.area_cm2 < c.rework_ink_cm2 or seen.box is None or self.rework_count >= c.max_rework:
                break
            region = seen.box + np.array([-0.005, -0.005, 0.005, 0.005])
            self.rework_count += 1
        # P5: return the tool, release, retract
        rest, holder_yaw = env.holder_pose
        pad_yaw = _yaw_of(env.pad_frame()[1])
        holder_yaw += np.pi * np.round((pad_yaw - holder_yaw) / np.pi)  # the pad is symmetric under π
        miss = _rz(u(0, 2 * np.pi))[:, 0] * c.release_offset
        place = self._tcp_for_pad(rest + miss + _UP * 0.002, _rz(holder_yaw), pad_in_tcp)
        above = (place[0] + _UP * c.lift, place[1])
        yield from self._move(above, u(*c.speed), Phase.P5)
        yield from self._move(place, u(*c.approach_speed), Phase.P5)
        yield from self._hold(0.2, Phase.P5)
        self._gripper = 0.0
        yield from self._hold(u(0.5, 0.7), Phase.P5)
        yield from self._move((place[0] + _UP * c.lift, place[1]), u(*c.speed), Phase.P5)
        yield from self._hold(0.3, Phase.P5)

    def _wipe(self, region: np.ndarray, pad_in_tcp: Pose) -> Generator[Step, None, None]:
        """P2 (transport, contact), P3 (led strokes in contact), P4 (lift off, step back, inspect)."""
        c, sc = self.config, self.env.config.scene
        top = sc.board_thickness
        u = self.rng.uniform
        strokes = self.plan(region)
        R_pad = _rz(self.rng.normal(0.0, c.yaw_noise))
        depth = u(*c.press_depth)
        first = strokes[0]
        yield from self._move(
            self._tcp_for_pad(np.r_[first, top + c.hover], R_pad, pad_in_tcp), u(*c.speed), Phase.P2
        )
        touch = self._tcp_for_pad(np.r_[first, top - depth], R_pad, pad_in_tcp)
        yield from self._move(
            touch, u(*c.approach_speed), Phase.P2, until=lambda: self.info["contact_force"] >= c.contact_force
        )
        yield from self._move(touch, 0.05, Phase.P3)
        lead = u(*c.lead)
        for xy in strokes[1:]:
            yield from self._stroke(xy, top - depth, lead, R_pad, pad_in_tcp)
        up = self._pose[0] + _UP * (depth + c.liftoff)
        yield from self._move((up, self._pose[1]), u(*c.speed) * 0.6, Phase.P4)
        bx, by = sc.board_center
        look = np.r_[
            bx - sc.board_half - c.inspect_back,
            by + u(-c.inspect_side, c.inspect_side),
            top + u(*c.inspect_height),
        ]
        yield from self._move(self._tcp_for_pad(look, R_pad, pad_in_tcp), u(*c.speed), Phase.P4)
        yield from self._hold(u(*c.inspect_pause), Phase.P4)

    def _stroke(
        self, goal: np.ndarray, z: float, lead: float, R_pad: np.ndarray, pad_in_tcp: Pose
    ) -> Generator[Step, None, None]:
        """Drive the pressed pad to ``goal`` with the attractor ``lead`` (+ push) ahead of it (P3)."""
        c = self.config
        push, stuck, prev = 0.0, 0, None
        relax = np.exp(-self.dt / c.push_relax)
        for k in range(round(c.stroke_timeout / self.dt)):
            pad = self.env.pad_frame()[0][:2]
            to_go = goal - pad
            dist = float(np.linalg.norm(to_go))
            if dist < c.stroke_tol:
                return
            ahead = to_go / dist
            speed = 0.0 if prev is None else float((pad - prev) @ ahead) / self.dt
            prev = pad
            ramp = min(1.0, (k + 1) * self.dt / c.lead_ramp)
            stuck = stuck + 1 if speed < c.stuck_speed and ramp == 1.0 else 0
            if stuck >= c.stuck_ticks:
                push = min(push + c.push_rate * self.dt, c.push_max)
            elif stuck == 0:
                push *= relax
            self.pushes.append(push)
            reach = lead * ramp + push
            self._pose = self._tcp_for_pad(np.r_[pad + reach * ahead, z], R_pad, pad_in_tcp)
            yield self._action(), Phase.P3

    def plan(self, region: np.ndarray) -> list[np.ndarray]:
        """Boustrophedon pad-centre waypoints covering region = [x_lo, y_lo, x_hi, y_hi] (world).

        Columns run along y, from the near (−x) column outwards, spaced at most
        2·pad_half_x·(1 − ``column_overlap``) apart. The outer columns' pad edges lie ``edge_margin``
        outside the region (2 cm in Benchmark v4: the ±8 mm column jitter plus 1.2 cm of placement
        error; 0 in v3, where a column jittered inwards left a strip), so a 20 cm region under the
        10 cm pad gets three columns (7 cm apart) and a small re-wipe box one or two. The first
        stroke starts at the y end nearer the holder, where the tool comes from on the first wipe,
        and every re-wipe keeps that routine.
        """
        c, sc = self.config, self.env.config.scene
        px, py = sc.pad_half[:2]
        x_lo, y_lo, x_hi, y_hi = region
        m = c.edge_margin
        span = x_hi - x_lo - 2 * (px - m)  # between the outermost column centres
        wide = span > 0  # else one stroke down the middle
        n = 1 + int(np.ceil(span / (2 * px * (1 - c.column_overlap)) - 1e-9)) if wide else 1
        xs = np.linspace(x_lo + px - m, x_hi - px + m, n) if wide else np.full(1, 0.5 * (x_lo + x_hi))
        xs = xs + self.rng.uniform(-c.column_jitter, c.column_jitter, len(xs))
        over = self.rng.uniform(*c.overshoot)
        ya, yb = y_lo + py - over, y_hi - py + over
        if yb - ya < 0.04:  # a short dirty strip: still stroke across it
            mid = 0.5 * (ya + yb)
            ya, yb = mid - 0.02, mid + 0.02
        bx, by = sc.board_center
        lim_x, lim_y = sc.board_half - px - 0.005, sc.board_half - py - 0.005
        xs = np.clip(xs, bx - lim_x, bx + lim_x)
        ya, yb = np.clip((ya, yb), by - lim_y, by + lim_y)
        ends = (ya, yb) if self.env.holder_pose[0][1] <= by else (yb, ya)
        pts = []
        for i, x in enumerate(xs):
            y0, y1 = ends if i % 2 == 0 else ends[::-1]
            pts += [np.array([x, y0]), np.array([x, y1])]
        return pts

    # ------------------------------------------------------------------ primitives
    def _move(
        self, target: Pose, speed: float, phase: Phase, until: Callable[[], bool] | None = None
    ) -> Generator[Step, None, None]:
        p0, R0 = self._pose
        p1, R1 = target
        rel = (SO3.from_matrix(R0).inverse() @ SO3.from_matrix(R1)).log()
        T = max(
            float(np.linalg.norm(p1 - p0)) / speed,
            float(np.linalg.norm(rel)) / self.config.turn_rate,
            2 * self.dt,
        )
        n = max(round(T / self.dt), 1)
        for k in range(1, n + 1):
            tau = k / n
            s = tau**3 * (10 - 15 * tau + 6 * tau**2)
            self._pose = (p0 + s * (p1 - p0), R0 @ SO3.exp(s * rel).as_matrix())
            yield self._action(), phase
            if until is not None and until():
                return

    def _hold(self, seconds: float, phase: Phase) -> Generator[Step, None, None]:
        for _ in range(max(round(seconds / self.dt), 1)):
            yield self._action(), phase

    def _action(self) -> np.ndarray:
        p, R = self._pose
        return np.r_[p, rotvec_from_matrix(R), self._gripper]

    def _pad_in_tcp(self) -> Pose:
        """Pad pose in the TCP frame, fixed by the grasp weld."""
        d, ids = self.env.data, self.env.ids
        R_tcp = d.site_xmat[ids.tcp_site].reshape(3, 3)
        p_pad, R_pad = self.env.pad_frame()
        return R_tcp.T @ (p_pad - d.site_xpos[ids.tcp_site]), R_tcp.T @ R_pad

    @staticmethod
    def _tcp_for_pad(p_pad: np.ndarray, R_pad: np.ndarray, pad_in_tcp: Pose) -> Pose:
        p_rel, R_rel = pad_in_tcp
        R_tcp = R_pad @ R_rel.T
        return p_pad - R_tcp @ p_rel, R_tcp


def run_expert_episode(
    seed: int,
    friction: str = "nominal",
    image_size: int = 64,
    max_ticks: int | None = None,
    scene: str = "fixed",
    config: ExpertConfig | None = None,
    render: bool = True,
) -> Episode:
    """One scripted demonstration. Frame t = observation at tick t + action commanded at tick t.

    ``render=False`` records no policy images (the expert still renders its inspections): 3-4x
    cheaper, for the physics-only checks that read only the metadata.
    """
    cfg = EnvConfig(image_size=image_size, render=render)
    env = WipeEnv(cfg if max_ticks is None else replace(cfg, time_limit=max_ticks))
    try:
        obs, info = env.reset(seed=seed, options={"friction": friction, "scene": scene})
        start_img = env.render_board()
        expert = ScriptedExpert(env, np.random.default_rng([seed, 0x57495045]), config)
        images: dict[str, list[np.ndarray]] = {n: [] for n in obs["pixels"]}
        states, actions, phases = [], [], []
        ended = False
        while not ended:
            step = expert.act(info)
            if step is None:
                break
            action, phase = step
            for n, im in obs["pixels"].items():
                images[n].append(im)
            states.append(obs["agent_pos"])
            actions.append(action.astype(np.float32))
            phases.append(int(phase))
            obs, _, terminated, truncated, info = env.step(action)
            ended = terminated or truncated
        end_img = env.render_board()
        env_rest_error = env.tool_rest_error()
    finally:
        env.close()
    legal = WIPING_GRAPH.is_legal_sequence(phases)
    success = bool(expert.finished and info["tool_returned"] and legal and not info["diverged"])
    meta = {
        "seed": seed,
        "friction": info["friction"],
        "scene": scene,
        "benchmark": BENCHMARK,
        "source": "scripted",
        "success": success,
        "wipe_completion": wipe_completion(start_img, end_img),  # paper metric, board images
        "dirt_remaining": info["dirt_remaining"],  # privileged texel count, for comparison
        "rework_count": expert.rework_count,
        "inspection_ink_cm2": [round(r.area_cm2, 3) for r in expert.inspections],
        "push_max": round(max(expert.pushes, default=0.0), 4),
        "tool_rest_error": [round(v, 4) for v in env_rest_error],
        "n_ticks": len(phases),
        "diverged": bool(info["diverged"]),
    }
    return Episode(
        images={n: np.stack(v) for n, v in images.items()},
        state=np.stack(states),
        action=np.stack(actions),
        phase=np.array(phases, dtype=np.int64),
        meta=meta,
    )


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _yaw_of(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _wrap_half(a: float) -> float:
    """Angle folded into [-π/2, π/2) modulo π."""
    return float((a + np.pi / 2) % np.pi - np.pi / 2)


def _mat(quat: np.ndarray) -> np.ndarray:
    return SO3(np.asarray(quat, dtype=float)).as_matrix()
