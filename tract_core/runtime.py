"""The control loop: observation -> Phase Manager -> policy -> temporal ensemble -> integrator -> env.

One :class:`ControlLoop` runs any policy that implements :class:`tract_core.policy.base.Policy` at
30 Hz under one of the paper's six variants and emits one :class:`TickRecord` per tick; the
dashboard, the rerun logger and the evaluation read nothing else.

Choices the paper leaves open (also in docs/fidelity.md):

- v_tick: a tick is valid when its observation is finite and fresh (the env delivered frames this
  tick) and the previous command was applied without divergence. Workspace or step clamps do not
  invalidate a tick: they are routine near the box edge and would freeze the Manager there.
- e_exec (execution epoch) is bumped by :meth:`ControlLoop.invalidate` (a pause, a manual
  intervention, a teleop takeover): predictions and ACKs made before it no longer count.
- The executed command that enters h_exec is the attractor the env actually applied (after its
  clamps) plus the gripper command, so the history holds what was executed, not what was asked.
- A0 runs ACT's ungated ensemble (no lineage; ACT has no phase); every other variant gates the
  ensemble by (episode, accepted phase, q_t, e_exec) and freshness.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

from tract_core.ensemble import Lineage, TemporalEnsemble
from tract_core.integrator import Ack, Context, IntegratorConfig, RawChunk, ResponseDeficitIntegrator
from tract_core.manager import PhaseManager, PhaseManagerConfig
from tract_core.policy.base import Policy
from tract_core.se3 import action_from_pos_wxyz, pose_from_pos_wxyz
from tract_core.spaces import ACTION_DIM
from tract_core.task_graph import WIPING_GRAPH, TaskGraph
from tract_core.telemetry import TickRecord


@dataclass(frozen=True)
class Variant:
    """Which parts of TRACT are switched on (paper, Experiments)."""

    name: str
    arch: str  # the checkpoint architecture it runs
    phase: Literal["none", "chronological", "raw"]
    integrator: bool

    @property
    def routed(self) -> bool:
        return self.arch == "tract"

    @property
    def uses_phase(self) -> bool:
        return self.phase != "none"


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("A0", "act", "none", integrator=False),
        Variant("A1", "act_phase", "chronological", integrator=False),
        Variant("TP", "tract", "raw", integrator=False),
        Variant("TU", "flat", "chronological", integrator=True),
        Variant("TR", "tract", "chronological", integrator=False),
        Variant("TF", "tract", "chronological", integrator=True),
    )
}
ARCH_FOR_VARIANT: dict[str, str] = {name: v.arch for name, v in VARIANTS.items()}


def get_variant(name: str) -> Variant:
    key = name.upper().replace("_", "")
    if key not in VARIANTS:
        raise ValueError(f"unknown variant {name!r}; choose from {', '.join(VARIANTS)}")
    return VARIANTS[key]


class ControlLoop:
    """Wires one environment and one policy for one variant; call :meth:`reset`, then :meth:`tick`."""

    def __init__(
        self,
        env,
        policy: Policy,
        variant: str | Variant = "TF",
        *,
        manager_config: PhaseManagerConfig | None = None,
        integrator_config: IntegratorConfig | None = None,
        graph: TaskGraph = WIPING_GRAPH,
        history: int = 10,
    ) -> None:
        self.variant = get_variant(variant) if isinstance(variant, str) else variant
        v = self.variant
        if policy.uses_phase != v.uses_phase or policy.routed != v.routed:
            raise ValueError(
                f"variant {v.name} needs a {v.arch!r} policy "
                f"(uses_phase={v.uses_phase}, routed={v.routed}); got uses_phase={policy.uses_phase}, "
                f"routed={policy.routed}"
            )
        self.env, self.policy, self.graph = env, policy, graph
        self.manager: PhaseManager | None = None
        if v.uses_phase:
            mode = "raw" if v.phase == "raw" else "chronological"
            cfg = manager_config or PhaseManagerConfig()
            self.manager = PhaseManager(graph, PhaseManagerConfig.from_dict({**cfg.to_dict(), "mode": mode}))
        self.integrator = ResponseDeficitIntegrator(integrator_config) if v.integrator else None
        self.ensemble = TemporalEnsemble(policy.horizon)
        self.history = history
        self.episode = -1
        self.done = True
        self.done_reason: str | None = None

    # ------------------------------------------------------------------ lifecycle
    def reset(self, seed: int | None = None, friction: str = "nominal", scene: str = "fixed") -> dict:
        """Start a new episode: env, policy state, Manager, ensemble, integrator, lineage."""
        self.obs, self.info = self.env.reset(seed=seed, options={"friction": friction, "scene": scene})
        self.seed, self.friction, self.scene = seed, friction, scene
        self.policy.reset()
        if self.manager is not None:
            self.manager.reset()
        if self.integrator is not None:
            self.integrator.reset()
        self.ensemble.clear()
        self.episode += 1
        self.epoch = 0
        self.t = 0
        self._exec: deque[np.ndarray] = deque(maxlen=self.history)
        self._real_prev = None
        self._real_now = pose_from_pos_wxyz(np.asarray(self.info["ee_pose"]))
        self._ack: Ack | None = None
        self._applied = True
        self._s_prev = 0.0
        self.done, self.done_reason = False, None
        return self.obs

    def invalidate(self) -> None:
        """Bump the execution epoch e_exec: old predictions and ACKs stop counting."""
        self.epoch += 1
        self.ensemble.clear()
        self._ack = None

    # ------------------------------------------------------------------ one tick
    def tick(self) -> TickRecord:
        if self.done:
            raise RuntimeError("episode is over; call reset()")
        v, t = self.variant, self.t
        rec = TickRecord(tick=t, time_s=t / self.env.config.tick_hz, episode=self.episode, variant=v.name)
        rec.images = self.obs["pixels"]
        rec.ee_pose = np.asarray(self.info["ee_pose"])
        rec.v_tick = self._v_tick()

        # Phase Manager (Eq. 5): the accepted phase c_t from this tick's evidence and c_{t-1}.
        prev = self.manager.phase if self.manager is not None else None
        evidence = self.policy.observe(self.obs, self._exec_history(), prev)
        if self.manager is not None and evidence is not None:
            raw_mode = v.phase == "raw"
            decision = self.manager.step(
                evidence.raw_phase,
                None if raw_mode else evidence.p_adv,
                None if raw_mode else evidence.e_rw,
                rec.v_tick,
            )
            rec.raw_phase, rec.p_adv, rec.e_rw = evidence.raw_phase, evidence.p_adv, evidence.e_rw
            rec.accepted_phase, rec.transition, rec.rework = (
                decision.phase,
                decision.transition,
                decision.rework,
            )
            if decision.transition:
                self.ensemble.clear()
                kind = "rework" if decision.rework else decision.event
                rec.events.append(f"{kind} P{decision.previous}->P{decision.phase}")
        phase = self.manager.phase if self.manager is not None else None
        q = self.manager.transition_seq if self.manager is not None else 0
        rec.transition_seq, rec.epoch = q, self.epoch

        # Policy (Eqs. 6-8) and the temporal ensemble, under the current lineage.
        chunk = self.policy.generate(phase)
        rec.new_chunk = True
        if chunk.gamma is not None:
            rec.gamma = np.asarray(chunk.gamma)
            rec.k_t = int(np.argmax(chunk.pi)) if chunk.pi is not None else None
        lineage = Lineage(self.episode, phase, q, self.epoch) if v.uses_phase else None
        self.ensemble.add(chunk.actions, t, lineage)
        fused = self.ensemble.fuse(t, lineage)
        te_action = fused.action if fused is not None else np.asarray(chunk.actions[0], dtype=float)
        rec.policy_action = te_action

        # Integrator (Eqs. 10-12): arm-only correction of the TE command.
        command = te_action
        context = Context(phase if phase is not None else -1, q, self.epoch)
        if self.integrator is not None:
            out = self.integrator.step(
                tick=t,
                context=context,
                te_action=te_action,
                real_prev=self._real_prev,
                real_now=self._real_now,
                raw_chunk=RawChunk(np.asarray(chunk.actions), t, context),
                ack=self._ack,
            )
            command = out.command
            rec.s, rec.rho, rec.e_tilde, rec.R = out.s, out.rho, out.e_tilde, out.R
            rec.correction, rec.integrator_event = out.delta_xi, out.event
            if out.event not in (None, "decay") and self._s_prev > 0.0:
                rec.events.append(f"integrator reset ({out.event})")
            self._s_prev = out.s
        rec.command = command

        # Environment: one 30 Hz tick of 1 kHz impedance control.
        self.obs, _, terminated, truncated, self.info = self.env.step(command)
        info = self.info
        clamps = dict(info.get("clamps", {}))
        rec.clamps = clamps
        rec.events.extend(f"clamp {k}" for k, on in clamps.items() if on)
        rec.attractor_pose = np.asarray(info["attractor_pose"])
        rec.oracle_phase = info.get("oracle_phase")
        rec.dirt_remaining = info.get("dirt_remaining")
        rec.contact_force = info.get("contact_force")
        rec.pad_mu = info.get("pad_mu")
        rec.grasped = info.get("grasped")
        self._applied = not info.get("diverged", False)
        self._ack = Ack(
            context, command_tick=t, response_tick=t + 1, applied=self._applied and not any(clamps.values())
        )
        self._exec.append(action_from_pos_wxyz(rec.attractor_pose, float(command[6])))
        self._real_prev, self._real_now = self._real_now, pose_from_pos_wxyz(np.asarray(info["ee_pose"]))
        self.t += 1
        if info.get("diverged", False):
            self.done, self.done_reason = True, "diverged"
            rec.events.append("diverged: simulation became unstable")
        elif terminated:
            self.done, self.done_reason = True, "terminated"
        elif truncated:
            self.done, self.done_reason = True, "time_limit"
        return rec

    def _v_tick(self) -> bool:
        state = np.asarray(self.obs["agent_pos"])
        fresh = all(im.size > 0 for im in self.obs["pixels"].values())
        return bool(self._applied and fresh and np.all(np.isfinite(state)))

    def _exec_history(self) -> np.ndarray:
        """Strictly past executed commands, oldest first: float[k, 7] with k ≤ ``history``."""
        if not self._exec:
            return np.zeros((0, ACTION_DIM))
        return np.stack(self._exec)
