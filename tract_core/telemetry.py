"""The one per-tick telemetry record.

The control loop produces exactly one :class:`TickRecord` per 30 Hz tick. The dashboard's plots,
the rerun logger and the evaluation's metrics all read this record; none of them recompute what
it holds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class TickRecord:
    """Everything that happened in one control tick, in data-flow order.

    Phase fields are ``None`` for variants without phases (A0). Routing fields are ``None`` for
    unrouted policies. Integrator fields are ``None`` when the integrator is switched off.
    """

    # clock and lineage
    tick: int
    time_s: float
    episode: int
    variant: str
    transition_seq: int = 0  # q_t: number of accepted transitions so far
    epoch: int = 0  # e_exec: execution epoch, bumped whenever executed lineage is invalidated

    # Phase Manager (Eq. 4)
    raw_phase: int | None = None  # c̃_t, argmax of the phase logits
    accepted_phase: int | None = None  # c_t
    p_adv: float | None = None
    e_rw: float | None = None
    v_tick: bool = True
    transition: bool = False  # an accepted transition happened this tick
    rework: bool = False  # ... and it was a registered rework edge

    # routing (Eqs. 5-7)
    gamma: np.ndarray | None = None  # (H,) γ_{t,j}
    k_t: int | None = None  # argmax_k π_t(k) in {0..H}
    new_chunk: bool = False  # a fresh chunk was generated this tick

    # integrator (Eqs. 8-10)
    s: float | None = None
    rho: float | None = None
    e_tilde: float | None = None
    R: float | None = None
    correction: np.ndarray | None = None  # (6,) Δξ body twist (v, ω)
    integrator_event: str | None = None  # reset / decay reason, if any

    # commands
    policy_action: np.ndarray | None = None  # (7,) ensemble output before the integrator
    command: np.ndarray | None = None  # (7,) what was sent to the environment
    ee_pose: np.ndarray | None = None  # (7,) actual TCP pose: position + quaternion wxyz
    attractor_pose: np.ndarray | None = None  # (7,) commanded attractor after env clamps, pos + wxyz

    # environment facts (privileged; for display and evaluation, never policy input)
    oracle_phase: int | None = None
    dirt_remaining: float | None = None
    contact_force: float | None = None
    pad_mu: float | None = None  # sliding μ under the pad, normal-force weighted (None: no contact)
    grasped: bool | None = None
    clamps: dict[str, bool] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)

    # references to this tick's policy camera frames (not copied)
    images: dict[str, np.ndarray] = field(default_factory=dict)

    def scalars(self) -> dict[str, float]:
        """Flat numeric view used by plots and tables (missing values are NaN)."""

        def f(x: float | int | bool | None) -> float:
            return float("nan") if x is None else float(x)

        return {
            "raw_phase": f(self.raw_phase),
            "accepted_phase": f(self.accepted_phase),
            "p_adv": f(self.p_adv),
            "e_rw": f(self.e_rw),
            "v_tick": f(self.v_tick),
            "k_t": f(self.k_t),
            "s": f(self.s),
            "rho": f(self.rho),
            "e_tilde": f(self.e_tilde),
            "R": f(self.R),
            "transition_seq": f(self.transition_seq),
            "oracle_phase": f(self.oracle_phase),
            "dirt_remaining": f(self.dirt_remaining),
            "contact_force": f(self.contact_force),
            "pad_mu": f(self.pad_mu),
        }
