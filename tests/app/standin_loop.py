"""Dashboard test helpers: the real ControlLoop on the real WipeEnv, driven by a stand-in policy.

The stand-in is not a learned policy: it circles the attractor above the board, advances its raw
phase on a schedule and routes its chunks with a boundary that moves towards the next scheduled
switch. The Manager, ensemble, integrator and env around it are the real ones, so the dashboard
sees genuine TickRecords. Tests that need the trained TRACT checkpoint skip until one ships.
"""

from __future__ import annotations

import numpy as np

from app.rerun_viewer import free_port
from app.session import LoopFactory, RunConfig, SessionConfig
from app.stack import ServeConfig, Stack
from tract_core.policy.base import Chunk, PhaseEvidence
from tract_core.runtime import VARIANTS, ControlLoop
from tract_core.sim.env import EnvConfig, WipeEnv

H = 30
PHASE_TICKS = 45  # the stand-in proposes the next phase every 1.5 s


class CirclePolicy:
    """Attractor on a 8 cm circle 25 cm above the board, pad down; chunk j predicts tick t + j."""

    def __init__(self, uses_phase: bool, routed: bool, nan_after: int | None = None) -> None:
        self.horizon, self.uses_phase, self.routed = H, uses_phase, routed
        self.nan_after = nan_after
        self.n = 0

    def reset(self) -> None:
        self.n = 0

    def observe(self, obs: dict, exec_history: np.ndarray, prev_phase: int | None) -> PhaseEvidence | None:
        self.n += 1
        if not self.uses_phase:
            return None
        scheduled = min(self.n // PHASE_TICKS, 5)
        logits = np.full(6, -4.0)
        logits[scheduled] = 4.0
        advance = prev_phase is not None and scheduled > prev_phase
        return PhaseEvidence(logits, scheduled, 0.95 if advance else 0.05, 0.0)

    def generate(self, phase: int | None) -> Chunk:
        t = self.n - 1 + np.arange(H)
        angle = 2 * np.pi * t / 120.0
        actions = np.zeros((H, 7))
        actions[:, 0] = 0.55 + 0.08 * np.cos(angle)
        actions[:, 1] = 0.10 + 0.08 * np.sin(angle)
        actions[:, 2] = 0.25
        if self.nan_after is not None and self.n > self.nan_after:
            actions[:] = np.nan
        if not self.routed:
            return Chunk(actions, None, None)
        k = int(np.clip(PHASE_TICKS - self.n % PHASE_TICKS, 0, H))
        pi = np.full(H + 1, 0.02 / H)
        pi[k] += 0.98
        return Chunk(actions, np.cumsum(pi)[:H], pi)


def stand_in_factory(nan_after: int | None = None, time_limit: int = 1800) -> LoopFactory:
    """Each loop gets its own WipeEnv, built in the sim thread that renders it (EGL is per thread)."""

    def make(run: RunConfig) -> ControlLoop:
        v = VARIANTS[run.variant]
        env = WipeEnv(EnvConfig(time_limit=time_limit))
        return ControlLoop(env, CirclePolicy(v.uses_phase, v.routed, nan_after), variant=run.variant)

    return make


def make_stack(tmp_path, factory: LoopFactory | None = None, **overrides) -> Stack:
    config = ServeConfig(
        port=free_port(),
        viser_port=free_port(),
        results=tmp_path / "results",
        session=SessionConfig(recordings=tmp_path / "recordings"),
        **overrides,
    )
    stack = Stack(config, factory or stand_in_factory())
    stack.serve_in_thread()
    return stack
