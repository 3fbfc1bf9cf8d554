"""The causal response-deficit integrator (paper Sec. III-D, Eqs. 10-12).

Per tick, with all increments in σ-normalised body-frame twists per tick (δ_σ, ``tract_core.se3``):

    u_t  = δ_σ(T^raw,0, T^raw,q') / q'   if the raw path is valid, else g^TE_t        (Eq. 10)
    y_t  = δ_σ(T^real_{t-1}, T^real_t)
    d_t  = unit(fuse(u^raw_t, g^TE_t)), translation projected onto the real-motion subspace
    ρ_t  = clip(⟨y_t, d_t⟩ / max(⟨u_t, d_t⟩, ε), 0, 1),    e^resp_t = 1 - ρ_t
    R_t  = Σ_b w̄_b [⟨V_b, v̂_b⟩]_+ / θ_{b,c},               ẽ_t = clip(e^resp_t (1 - R_t), 0, 1)
    s_t  = (1 - α) s_{t-1} + α ẽ_t,   α = 1 - exp(-1 / (f τ_rise))                     (Eq. 11)
    Δξ_t = s_t [g_p v̂_p ; g_ω v̂_ω],   T^cmd_t = T^TE_t Exp(Δξ_t)                        (Eq. 12)

with b ∈ {p, ω} the translation and rotation blocks, v̂_b = unit((σ ⊙ d_t)_b) the physical intent
direction, w̄_b = |d_b|² / |d|² its share of the σ-normalised intent, V_b = f (σ ⊙ y_t)_b the realised
body velocity (m/s, rad/s) and g^TE the exponentially weighted per-tick trend of the TE command.

Guards, in order: an inactive phase, a context change κ_t ≠ κ_{t-1}, a missing or ineligible ACK,
intent below ``min_intent``, and a reversed intent each reset s to 0 and output T^TE unchanged.
Confirmed recovery (ρ ≥ ``recovery_rho`` on ``recovery_ticks`` consecutive updates) further decays s
by exp(-1 / (f τ_decay)). The correction writes only the arm attractor: the gripper command is copied
bit for bit and phase and route are not inputs. docs/fidelity.md explains each interpretation.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from itertools import pairwise

import numpy as np
from mink.lie import SE3, SO3

from tract_core.se3 import apply_body_twist, delta_sigma
from tract_core.spaces import ACTION_DIM, STATE_DIM, action_to_pose, pose_to_action
from tract_core.task_graph import WIPING_GRAPH


@dataclass(frozen=True)
class Context:
    """κ_t = (c_t, q_t, e_exec): accepted phase, transition sequence, execution epoch."""

    phase: int
    transition_seq: int
    epoch: int


@dataclass(frozen=True)
class Ack:
    """The environment's acknowledgement of the command issued at ``command_tick``.

    It is eligible at tick t when the command was applied as issued (not clamped, no divergence),
    was issued under the current context κ_t, and the realised pose T^real_t handed to the integrator
    was measured at ``response_tick`` = t, after that command: 0 < t - command_tick ≤ ``ack_max_lag``.
    """

    context: Context
    command_tick: int
    response_tick: int
    applied: bool


@dataclass(frozen=True)
class RawChunk:
    """The newest raw chunk (before the ensemble): query j is the action for instant ``tick`` + j."""

    actions: np.ndarray  # (H, 7)
    tick: int
    context: Context


@dataclass(frozen=True)
class PhaseParams:
    """Per-phase integrator parameters (g in m / rad at s = 1, θ in m/s / rad/s, τ in s)."""

    active: bool = True
    g_p: float = 0.02
    g_w: float = 0.05
    theta_p: float = 0.02
    theta_w: float = 0.2
    tau_rise: float = 0.5
    tau_decay: float = 0.3


@dataclass(frozen=True)
class IntegratorConfig:
    """Integrator parameters; ``phases[c]`` holds phase c's :class:`PhaseParams`."""

    sigma: tuple[float, ...] = (0.1, 0.1, 0.1, 0.2, 0.2, 0.2)  # pose part of the action std
    phases: tuple[PhaseParams, ...] = field(
        default_factory=lambda: tuple(PhaseParams() for _ in range(WIPING_GRAPH.num_phases))
    )
    fps: float = 30.0  # control rate f
    eps: float = 1e-9  # ε of ρ, in σ units per tick
    lookahead: int = 5  # q', queries of the raw path that define the intent
    max_raw_age: int = 0  # ticks a raw chunk stays usable after it was generated
    ack_max_lag: int = 1  # ticks between the acknowledged command and the response measurement
    trend_tau: float = 0.2  # s, time constant of the TE trend g^TE
    raw_weight: float = 0.5  # weight of the raw path against the TE trend in d_t
    min_intent: float = 0.05  # σ units per second: below it the intent is insufficient
    reversal_cos: float = 0.0  # cos(angle) below which two directions count as reversed
    block_min_weight: float = 0.05  # w̄_b below which block b is treated as carrying no intent
    recovery_rho: float = 0.8
    recovery_ticks: int = 3
    subspace_tau: float = 2.0  # s, memory of the real-motion second moment
    subspace_ratio: float = 0.01  # eigenvalue ratio below which a translation axis is constrained
    subspace_min_speed: float = 0.005  # m/s RMS: less realised motion than this defines no subspace

    def __post_init__(self) -> None:
        if len(self.sigma) != 6 or min(self.sigma) <= 0.0:
            raise ValueError("sigma must hold six positive entries")
        if self.lookahead < 1 or self.recovery_ticks < 1 or self.ack_max_lag < 1 or self.max_raw_age < 0:
            raise ValueError("lookahead, recovery_ticks and ack_max_lag must be ≥ 1, max_raw_age ≥ 0")
        if not 0.0 <= self.raw_weight <= 1.0:
            raise ValueError("raw_weight must lie in [0, 1]")
        for p in self.phases:
            if min(p.theta_p, p.theta_w, p.tau_rise, p.tau_decay) <= 0.0:
                raise ValueError("θ and τ must be positive")

    def alpha(self, phase: int) -> float:
        """α = 1 - exp(-1 / (f τ_rise)) of Eq. (11)."""
        return 1.0 - np.exp(-1.0 / (self.fps * self.phases[phase].tau_rise))

    def decay(self, phase: int) -> float:
        """Confirmed-recovery factor exp(-1 / (f τ_decay))."""
        return float(np.exp(-1.0 / (self.fps * self.phases[phase].tau_decay)))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["sigma"] = list(self.sigma)
        d["phases"] = [asdict(p) for p in self.phases]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> IntegratorConfig:
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown integrator parameters: {sorted(unknown)}")
        d = dict(d)
        if "sigma" in d:
            d["sigma"] = tuple(float(x) for x in d["sigma"])
        if "phases" in d:
            d["phases"] = tuple(PhaseParams(**p) for p in d["phases"])
        return cls(**d)


@dataclass(frozen=True)
class IntegratorStep:
    """One tick's output. Diagnostics that a reset tick never computed are NaN or None."""

    command: np.ndarray  # (7,) T^cmd as an action; command[6] is the TE gripper, untouched
    delta_xi: np.ndarray  # (6,) Δξ body twist (v, ω)
    s: float
    rho: float
    e_resp: float
    R: float
    e_tilde: float
    u: np.ndarray | None  # (6,) expected increment, σ units per tick
    y: np.ndarray | None  # (6,) realised increment, σ units per tick
    d: np.ndarray | None  # (6,) unit direction, σ units
    event: str | None  # reset reason ("inactive", "context", "ack", "intent", "reversal") or "decay"


def _unit(x: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(x))
    return x / n if n > 0.0 else np.zeros_like(x)


class ResponseDeficitIntegrator:
    """Stateful Eqs. (10)-(12); call :meth:`reset` at every episode start."""

    def __init__(self, config: IntegratorConfig | None = None) -> None:
        self.config = config or IntegratorConfig()
        self._sigma = np.asarray(self.config.sigma, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.s = 0.0
        self._context: Context | None = None
        self._te_prev: SE3 | None = None
        self._trend: np.ndarray | None = None
        self._d_prev: np.ndarray | None = None
        self._recovered = 0
        self._moment = np.zeros((3, 3))

    @property
    def trend(self) -> np.ndarray | None:
        """g^TE: exponentially weighted per-tick TE increment in σ units, None until two TE ticks."""
        return self._trend

    def step(
        self,
        *,
        tick: int,
        context: Context,
        te_action: np.ndarray,
        real_prev: SE3 | None,
        real_now: SE3,
        raw_chunk: RawChunk | None,
        ack: Ack | None,
    ) -> IntegratorStep:
        """Correct this tick's TE command ``te_action`` (7-D action) given the realised TCP poses."""
        cfg, c = self.config, context.phase
        if not 0 <= c < len(cfg.phases):
            raise ValueError(f"context phase {c} has no integrator parameters")
        params = cfg.phases[c]
        T_te, _ = action_to_pose(te_action)
        changed = self._context is not None and context != self._context
        if changed:
            self._trend = self._te_prev = None
        self._context = context
        self._update_trend(T_te)
        if real_prev is not None:
            self._update_subspace(real_prev, real_now)

        if not params.active:
            return self._reset("inactive", te_action)
        if changed:
            return self._reset("context", te_action)
        if real_prev is None or not self._ack_eligible(ack, tick, context):
            return self._reset("ack", te_action)

        u_raw = self._raw_intent(raw_chunk, tick, context)
        u = u_raw if u_raw is not None else self._trend
        if u is None or not self._significant(u):
            return self._reset("intent", te_action, u=u)
        trend = self._trend if self._trend is not None and self._significant(self._trend) else None
        if u_raw is not None and trend is not None and _unit(u_raw) @ _unit(trend) < cfg.reversal_cos:
            return self._reset("reversal", te_action, u=u)
        d = self._direction(u_raw, trend, real_now)
        if not d.any():
            return self._reset("intent", te_action, u=u)
        if self._d_prev is not None and d @ self._d_prev < cfg.reversal_cos:
            return self._reset("reversal", te_action, u=u, d=d)
        self._d_prev = d

        y = delta_sigma(real_prev, real_now, self._sigma)
        rho = float(np.clip((y @ d) / max(float(u @ d), cfg.eps), 0.0, 1.0))
        e_resp = 1.0 - rho
        v_hat, w_bar = self._blocks(d)
        V = cfg.fps * self._sigma * y
        R = float(
            w_bar[0] * max(float(V[:3] @ v_hat[:3]), 0.0) / params.theta_p
            + w_bar[1] * max(float(V[3:] @ v_hat[3:]), 0.0) / params.theta_w
        )
        e_tilde = float(np.clip(e_resp * (1.0 - R), 0.0, 1.0))
        alpha = cfg.alpha(c)
        self.s = (1.0 - alpha) * self.s + alpha * e_tilde
        self._recovered = self._recovered + 1 if rho >= cfg.recovery_rho else 0
        event = None
        if self._recovered >= cfg.recovery_ticks:
            self.s *= cfg.decay(c)
            event = "decay"

        delta_xi = self.s * np.concatenate([params.g_p * v_hat[:3], params.g_w * v_hat[3:]])
        command = pose_to_action(apply_body_twist(T_te, delta_xi), float(te_action[6]))
        return IntegratorStep(command, delta_xi, self.s, rho, e_resp, R, e_tilde, u, y, d, event)

    def _reset(
        self, reason: str, te_action: np.ndarray, u: np.ndarray | None = None, d: np.ndarray | None = None
    ) -> IntegratorStep:
        self.s = 0.0
        self._d_prev = d
        self._recovered = 0
        nan = float("nan")
        command = np.array(te_action, dtype=float)
        return IntegratorStep(command, np.zeros(6), 0.0, nan, nan, nan, nan, u, None, d, reason)

    def _significant(self, x: np.ndarray) -> bool:
        return float(np.linalg.norm(x)) * self.config.fps >= self.config.min_intent

    def _ack_eligible(self, ack: Ack | None, tick: int, context: Context) -> bool:
        return (
            ack is not None
            and ack.applied
            and ack.context == context
            and ack.response_tick == tick
            and 0 < tick - ack.command_tick <= self.config.ack_max_lag
        )

    def _raw_intent(self, raw: RawChunk | None, tick: int, context: Context) -> np.ndarray | None:
        """u^raw = δ_σ(T^raw,0, T^raw,q') / q' from a valid raw path, else None.

        Valid: the chunk was generated under κ_t, at most ``max_raw_age`` ticks ago, still covers
        the current instant plus q' queries, and those actions are finite.
        """
        if raw is None or raw.context != context:
            return None
        j0, q = tick - raw.tick, self.config.lookahead
        if not 0 <= j0 <= self.config.max_raw_age or j0 + q >= len(raw.actions):
            return None
        a0, aq = raw.actions[j0], raw.actions[j0 + q]
        if not (np.all(np.isfinite(a0)) and np.all(np.isfinite(aq))):
            return None
        return delta_sigma(action_to_pose(a0)[0], action_to_pose(aq)[0], self._sigma) / q

    def _update_trend(self, T_te: SE3) -> None:
        if self._te_prev is not None:
            inc = delta_sigma(self._te_prev, T_te, self._sigma)
            beta = 1.0 - np.exp(-1.0 / (self.config.fps * self.config.trend_tau))
            self._trend = inc if self._trend is None else (1.0 - beta) * self._trend + beta * inc
        self._te_prev = T_te

    def _update_subspace(self, real_prev: SE3, real_now: SE3) -> None:
        """EW second moment of the realised TCP velocity in the base frame (m²/s²)."""
        v = (real_now.translation() - real_prev.translation()) * self.config.fps
        beta = 1.0 - np.exp(-1.0 / (self.config.fps * self.config.subspace_tau))
        self._moment = (1.0 - beta) * self._moment + beta * np.outer(v, v)

    def _direction(self, u_raw: np.ndarray | None, trend: np.ndarray | None, real_now: SE3) -> np.ndarray:
        """d_t: fuse the unit raw-path and trend directions, then keep only the translation that
        lies in the real-motion subspace (rotation is kept whole)."""
        w = self.config.raw_weight
        if u_raw is not None and trend is not None:
            d = w * _unit(u_raw) + (1.0 - w) * _unit(trend)
        else:
            d = _unit(u_raw if u_raw is not None else trend)
        d = _unit(d)
        P = self._subspace_projector()
        if P is not None:
            R = real_now.rotation().as_matrix()
            sp = self._sigma[:3]
            d = d.copy()
            d[:3] = R.T @ (P @ (R @ (sp * d[:3]))) / sp
        # Intent that pointed almost entirely into the constrained axes leaves nothing to follow.
        return _unit(d) if float(d @ d) >= self.config.block_min_weight else np.zeros(6)

    def _subspace_projector(self) -> np.ndarray | None:
        """Projector onto the axes the TCP has really moved along, or None while too little motion
        has been seen to tell (then nothing is projected out)."""
        if np.trace(self._moment) < self.config.subspace_min_speed**2:
            return None
        lam, vec = np.linalg.eigh(self._moment)
        keep = vec[:, lam >= self.config.subspace_ratio * lam[-1]]
        return keep @ keep.T

    def _blocks(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """v̂ (unit physical direction per block, zero for a block without intent) and w̄."""
        w_bar = np.array([d[:3] @ d[:3], d[3:] @ d[3:]])
        w_bar = w_bar / w_bar.sum()
        v_hat = np.zeros(6)
        for b, sl in enumerate((slice(0, 3), slice(3, 6))):
            if w_bar[b] >= self.config.block_min_weight:
                v_hat[sl] = _unit(self._sigma[sl] * d[sl])
            else:
                w_bar[b] = 0.0
        return v_hat, w_bar


@dataclass(frozen=True)
class FitOptions:
    """The choices :func:`fit_integrator_params` makes where the paper only says that "task-specific
    phase parameters are estimated only after this freeze" (docs/fidelity.md, "Fitting")."""

    speed_fraction: float = 0.5  # θ = this x the median moving attractor speed
    sigma_floor: tuple[float, float] = (1e-3, 1e-2)  # m, rad
    moving_floor: tuple[float, float] = (1e-3, 1e-2)  # m/s, rad/s: slower pairs are pauses
    contact_force: float = 3.0  # N, |F_ext| from which a frame is in contact
    active_fraction: float = 0.5  # share of contact-moving pairs from which a phase is active
    push_quantile: float = 0.95  # the lead quantile that measures a push
    g_p_range: tuple[float, float] = (0.005, 0.03)  # m, floor and cap of a fitted g_p

    def __post_init__(self) -> None:
        if not 0.0 < self.active_fraction <= 1.0:
            raise ValueError("active_fraction must lie in (0, 1]")
        if not 0.5 <= self.push_quantile <= 1.0:
            raise ValueError("push_quantile must lie in [0.5, 1]")
        if not 0.0 < self.g_p_range[0] <= self.g_p_range[1]:
            raise ValueError("g_p_range must be (floor, cap) with 0 < floor <= cap")


@dataclass(frozen=True)
class PhaseFit:
    """What the demonstrations showed in one phase: the fit's report, not a runtime parameter."""

    pairs: int  # consecutive frame pairs of one episode, both labelled with the phase
    contact_moving_fraction: float  # share of those pairs in contact and moving
    lead_median: float | None  # m, attractor lead on the contact-moving pairs (None: there are none)
    lead_quantile: float | None  # m, its ``push_quantile`` quantile


@dataclass(frozen=True)
class IntegratorFit:
    """The fitted config and, per phase, the measurements it was derived from."""

    config: IntegratorConfig
    phases: tuple[PhaseFit, ...]
    options: FitOptions

    def report(self) -> dict:
        """JSON-ready report (the checkpoint's ``extra["integrator_fit"]``)."""
        return {"options": asdict(self.options), "phases": [asdict(p) for p in self.phases]}


def _attractor_lead(actions: np.ndarray, states: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """(a_i - p_i) along the attractor heading a_{i+1} - a_i for moving frame pairs i, in m.

    a_i is commanded at tick i, where the TCP was observed at p_i, so this is the spring offset
    that command adds along the motion (in contact: what pushes the tool on)."""
    heading = actions[pairs + 1, :3] - actions[pairs, :3]
    heading /= np.linalg.norm(heading, axis=1, keepdims=True)
    return np.einsum("ij,ij->i", actions[pairs, :3] - states[pairs, :3], heading)


def fit_integrator_params(
    actions: np.ndarray,
    states: np.ndarray,
    phases: np.ndarray,
    episode_index: np.ndarray,
    fps: float = 30.0,
    *,
    template: IntegratorConfig | None = None,
    options: FitOptions = FitOptions(),
) -> IntegratorFit:
    """Fit σ and, per phase, θ, ``active`` and g_p of Eqs. (10) and (12) from the demonstrations.

    ``actions`` [T, 7] and raw ``states`` [T, 13] (tract_core.spaces) are frame-aligned: state t is
    the observation at tick t, action t the command sent at tick t. A frame pair is two consecutive
    frames of one episode with the same phase label; pairs across a boundary are not demonstration
    motion. The rest of the config comes from ``template``.

    - σ: per-dimension std of the 6 pose dims of the action over all frames (the statistic the
      action normaliser uses), floored at ``sigma_floor`` so a constant dimension cannot divide by 0.
    - θ_{b,c}: ``speed_fraction`` x the median attractor speed of block b over the moving pairs of
      phase c (speed above ``moving_floor``); a phase with no moving pair keeps the template's θ.
    - active_c: the integrator exists for contact-driven motion, so phase c is active only where at
      least ``active_fraction`` of its pairs are contact-moving: |F_ext| ≥ ``contact_force`` and the
      attractor translating above the moving floor. A phase the template switches off stays off.
    - g_p,c of an active phase: the lead quantile ``push_quantile`` minus the median lead over its
      contact-moving pairs (:func:`_attractor_lead`), i.e. the extra lead the demonstrator used
      when pushing beyond its usual one, clipped to ``g_p_range``. g_ω keeps the template's value.
      An inactive phase keeps the template's g.
    """
    actions, states = np.asarray(actions, dtype=float), np.asarray(states, dtype=float)
    phases, episode_index = np.asarray(phases), np.asarray(episode_index)
    T = len(actions)
    if actions.shape != (T, ACTION_DIM) or states.shape != (T, STATE_DIM):
        raise ValueError(f"actions must be [T, {ACTION_DIM}] and states [T, {STATE_DIM}]")
    if len(phases) != T or len(episode_index) != T:
        raise ValueError("phases and episode_index must have one entry per frame")
    base = template or IntegratorConfig()
    sigma = np.maximum(actions[:, :6].std(axis=0), np.repeat(options.sigma_floor, 3))

    pair = (episode_index[1:] == episode_index[:-1]) & (phases[1:] == phases[:-1])
    lin = np.linalg.norm(np.diff(actions[:, :3], axis=0), axis=1) * fps
    rots = [SO3.exp(r) for r in actions[:, 3:6]]
    ang = np.array([np.linalg.norm((a.inverse() @ b).log()) for a, b in pairwise(rots)]) * fps
    contact = np.linalg.norm(states[:-1, 9:12], axis=1) >= options.contact_force
    contact_moving = contact & (lin > options.moving_floor[0])

    fitted, report = [], []
    for c, p in enumerate(base.phases):
        in_c = pair & (phases[:-1] == c)
        theta = [p.theta_p, p.theta_w]
        for b, speed in enumerate((lin, ang)):
            moving = speed[in_c & (speed > options.moving_floor[b])]
            if moving.size:
                theta[b] = options.speed_fraction * float(np.median(moving))
        pushes = np.flatnonzero(in_c & contact_moving)
        fraction = pushes.size / in_c.sum() if in_c.any() else 0.0
        active = p.active and bool(fraction >= options.active_fraction)
        median = quantile = None
        g_p = p.g_p
        if pushes.size:
            lead = _attractor_lead(actions, states, pushes)
            median, quantile = float(np.median(lead)), float(np.quantile(lead, options.push_quantile))
            if active:
                g_p = float(np.clip(quantile - median, *options.g_p_range))
        fitted.append(replace(p, active=active, g_p=g_p, theta_p=theta[0], theta_w=theta[1]))
        report.append(PhaseFit(int(in_c.sum()), float(fraction), median, quantile))
    config = replace(base, sigma=tuple(float(x) for x in sigma), phases=tuple(fitted), fps=fps)
    return IntegratorFit(config, tuple(report), options)
