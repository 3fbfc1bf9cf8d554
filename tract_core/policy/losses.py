"""Training objectives: the stage specification and every loss term (Eq. 9 and the history refinement).

All action terms work on normalised actions and average over the valid horizon V_t per sample
first, (1/|V_t|) Σ_{j∈V_t}, as Eq. 9 writes it, then over samples. Term definitions (docs/policy.md):

    action   L1 on the action (ACT: all 7 channels; flat/TRACT: the 6 arm channels)
    kl       ACT's KL(q(z|s,a*) || N(0, I)), summed over latent dims
    sb       -Σ_k y_t(k) log π_t(k) with the hard target y = onehot(k*)              (Eq. 9)
    sb_soft  the same with routing.boundary_target's soft target (a Gaussian of σ = soft_boundary_sigma
             queries around k*, one-hot for the terminal phase)
    route    BCE(γ_{t,j}, 1[j >= k*_t])  (γ against the route labels of Eq. 2)
    grip     BCE(σ(gripper logit on the route), expert gripper command)
    safe     hinge distance of the decoded attractor position outside the safety box
    alias    margin: the expert action must be closer to the labelled path (CURRENT or NEXT) than to
             the other one by ``alias_margin``, on non-terminal phases
    chunk7d  L1 on the full 7-D chunk (gripper as its normalised probability)
    overlap  L1 between chunks of consecutive ticks on the instants they share, same lineage only
    te       L1 between the ordinary-TE fusion of the sequence's chunks and the expert action
    phase / advance / rework   the Manager's CE and BCE terms (Eqs. 3-4); "ink" rework-evidence
             models fit A_rw after the stage instead (tract_core.train.rework), so they have no rework term
    ink      MSE of the ink reader's ι_t against log(1 + visible ink [cm²]) of the frame's overhead
             view (tract_core.sim.inspection.read_ink), on every frame: the dense target behind e_rw
             (policy.phase_heads; absent from "trunk" rework-evidence models)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor

NOMINAL_STAGES: tuple[str, ...] = ("N0", "N1", "N2", "N3")
STAGES: tuple[str, ...] = (*NOMINAL_STAGES, "manager")
MANAGER_TERMS: frozenset[str] = frozenset({"phase", "advance", "rework", "ink"})

ARCH_TERMS: dict[str, frozenset[str]] = {
    "act": frozenset({"action", "kl"}),
    "act_phase": frozenset({"action", "kl"}) | MANAGER_TERMS,
    "flat": frozenset({"action", "grip", "safe", "chunk7d", "overlap", "te"}) | MANAGER_TERMS,
    "tract": frozenset(
        {"action", "sb", "sb_soft", "route", "grip", "safe", "alias", "chunk7d", "overlap", "te"}
    )
    | MANAGER_TERMS,
}


def model_terms(arch: str, rework_evidence: str = "trunk") -> frozenset[str]:
    """The loss terms of one model: its arch's, less ``ink`` where A_rw reads the trunk (no ink reader),
    less ``rework`` where it reads the ink (A_rw is fitted after the Manager stage, train.rework)."""
    terms = ARCH_TERMS[arch]
    return terms - {"rework"} if rework_evidence == "ink" else terms - {"ink"}


ARCH_STAGES: dict[str, tuple[str, ...]] = {
    "act": ("N0",),
    "act_phase": ("N0", "manager"),
    "flat": STAGES,
    "tract": STAGES,
}
"""ACT is trained as ACT (one stage); the routed and flat generators share the full curriculum."""

_N0 = {"action": 10.0, "sb": 1.0, "route": 5.0, "grip": 10.0, "safe": 10.0, "alias": 1.0}  # Eq. 9
# History refinement "adds" its terms to the nominal objective (Method, after Eq. 9). The N0 terms
# stay, except its weight-1 hard boundary: N2 and N3 carry the paper's weight-0.2 boundary terms in
# its place, and N1 none. The history weights are ours (the paper gives none).
_REFINE = {**{k: w for k, w in _N0.items() if k != "sb"}, "chunk7d": 10.0, "overlap": 10.0, "te": 10.0}
_PRESETS: dict[str, dict[str, float]] = {
    "N0": _N0,
    "N1": _REFINE,
    "N2": {**_REFINE, "sb": 0.2},
    "N3": {**_REFINE, "sb_soft": 0.2},
    "manager": {"phase": 1.0, "advance": 1.0, "rework": 1.0, "ink": 1.0},
}
_ACT_N0 = {"action": 1.0, "kl": 10.0}  # ACT: L1 + kl_weight 10


@dataclass(frozen=True)
class StageSpec:
    """One training stage: its name, the oracle-to-predicted gate mix and the weight of every term.

    ``gate_mix`` = 0 decodes with the oracle route γ* = 1[j >= k*] (N0's start), 1 with the predicted
    soft gate; the trainer ramps it. Only the named terms are computed; "total" is Σ w·term.
    """

    name: str
    gate_mix: float = 1.0
    weights: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.name not in STAGES:
            raise ValueError(f"stage must be one of {STAGES}, got {self.name!r}")
        if not 0.0 <= self.gate_mix <= 1.0:
            raise ValueError("gate_mix must lie in [0, 1]")
        known = set().union(*ARCH_TERMS.values())
        if set(self.weights) - known:
            raise ValueError(f"unknown loss terms {sorted(set(self.weights) - known)}")
        manager = set(self.weights) & MANAGER_TERMS
        if manager and (self.name != "manager" or manager != set(self.weights)):
            raise ValueError("Manager terms belong to the 'manager' stage alone (separate optimizers)")

    @classmethod
    def preset(cls, name: str, arch: str, gate_mix: float = 1.0, rework_evidence: str = "trunk") -> StageSpec:
        """The documented weights of stage ``name``, restricted to the terms the model has (`model_terms`)."""
        if name not in ARCH_STAGES[arch]:
            raise ValueError(f"arch {arch!r} has no stage {name!r}; its stages are {ARCH_STAGES[arch]}")
        weights = _ACT_N0 if name == "N0" and arch in ("act", "act_phase") else _PRESETS[name]
        terms = model_terms(arch, rework_evidence)
        return cls(name, gate_mix, {k: w for k, w in weights.items() if k in terms})


def masked_mean(x: Tensor, valid: Tensor) -> Tensor:
    """(1/|V|) Σ_{j∈V} x_j per sample, then the mean over samples with a non-empty V: x, valid [N, H]."""
    count = valid.sum(-1)
    per_sample = (x * valid).sum(-1) / count.clamp(min=1)
    has = count > 0
    return per_sample[has].mean() if bool(has.any()) else x.sum() * 0.0


def l1(pred: Tensor, target: Tensor, valid: Tensor) -> Tensor:
    """Masked L1, the mean over channels per query: pred, target [N,H,A], valid [N,H]."""
    return masked_mean((pred - target).abs().mean(-1), valid)


def kl_standard_normal(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(μ, σ²) || N(0, I)) summed over latent dims, mean over samples (ACT)."""
    return (-0.5 * (1.0 + logvar - mu.pow(2) - logvar.exp())).sum(-1).mean()


def boundary_ce(logits: Tensor, target: Tensor) -> Tensor:
    """L_sb = -Σ_k y_t(k) log π_t(k), mean over samples (Eq. 9)."""
    return -(target * torch.log_softmax(logits, dim=-1)).sum(-1).mean()


def route_bce(gamma: Tensor, oracle_gamma: Tensor, valid: Tensor) -> Tensor:
    """L_route = mean_j BCE(γ_{t,j}, 1[c^route_{t+j} = n(c_t)]) over the valid horizon."""
    eps = 1e-6
    bce = F.binary_cross_entropy(gamma.clamp(eps, 1.0 - eps), oracle_gamma, reduction="none")
    return masked_mean(bce, valid)


def gripper_bce(logit: Tensor, target: Tensor, valid: Tensor) -> Tensor:
    """L_grip: BCE of the routed gripper logit against the expert command in [0, 1]."""
    return masked_mean(F.binary_cross_entropy_with_logits(logit, target, reduction="none"), valid)


def safety_hinge(pos: Tensor, lo: Tensor, hi: Tensor, valid: Tensor) -> Tensor:
    """L_safe = mean_j Σ_xyz ([lo - p]_+ + [p - hi]_+) on normalised attractor positions [N,H,3]."""
    return masked_mean((F.relu(lo - pos) + F.relu(pos - hi)).sum(-1), valid)


def alias_margin(
    cur: Tensor, nxt: Tensor, target: Tensor, oracle_gamma: Tensor, valid: Tensor, margin: float
) -> Tensor:
    """L_alias = mean_j [m + e_own - e_other]_+, e = per-query L1 of a pure path to the expert action.

    The labelled path is NEXT where j >= k* and CURRENT before; ``valid`` should exclude terminal
    phases, whose NEXT path is their own CURRENT path.
    """
    e_cur = (cur - target).abs().mean(-1)
    e_nxt = (nxt - target).abs().mean(-1)
    use_next = oracle_gamma > 0.5
    own = torch.where(use_next, e_nxt, e_cur)
    other = torch.where(use_next, e_cur, e_nxt)
    return masked_mean(F.relu(margin + own - other), valid)


def overlap_l1(chunks: Tensor, phase: Tensor, pad: Tensor) -> Tensor:
    """Consistency of a_{t,j} and a_{t+1,j-1} (same instant) for consecutive ticks of one lineage.

    chunks [B,L,H,7], phase [B,L] accepted-phase labels, pad [B,L,H].
    """
    same = (phase[:, 1:] == phase[:, :-1])[..., None]
    valid = same & ~pad[:, :-1, 1:] & ~pad[:, 1:, :-1]
    diff = (chunks[:, :-1, 1:] - chunks[:, 1:, :-1]).abs().mean(-1)
    return masked_mean(diff.flatten(0, 1), valid.flatten(0, 1))


def te_fuse(chunks: Tensor, phase: Tensor, pad: Tensor, decay: float) -> tuple[Tensor, Tensor]:
    """Ordinary temporal ensemble of a sequence's chunks at each of its ticks.

    For tick t the chunks s <= t of the same lineage (no phase change between s and t) that still
    cover t (t - s < H) are averaged with ACT's weights w_s ∝ exp(-m s) (the oldest weighs most).
    Returns the fused actions [B,L,7] and whether the tick had any prediction [B,L].
    """
    B, L, H, _ = chunks.shape
    s = torch.arange(L, device=chunks.device)
    offset = s[None, :] - s[:, None]  # [s, t] -> t - s
    covers = (offset >= 0) & (offset < H)
    seg = torch.cat([phase.new_zeros(B, 1), (phase[:, 1:] != phase[:, :-1]).long().cumsum(1)], 1)
    lineage = seg[:, :, None] == seg[:, None, :]  # [B, s, t]
    idx = offset.clamp(0, H - 1)
    preds = chunks[:, s[:, None], idx]  # [B, s, t, A]
    ok = covers & lineage & ~pad[:, s[:, None], idx]
    w = torch.exp(-decay * s.to(chunks.dtype))[None, :, None] * ok
    total = w.sum(1)
    fused = (w[..., None] * preds).sum(1) / total.clamp(min=1e-12)[..., None]
    return fused, total > 0


def te_l1(chunks: Tensor, phase: Tensor, pad: Tensor, expert: Tensor, decay: float) -> Tensor:
    """L1 between the TE-fused action of each tick and the expert action a*_t (expert [B,L,7])."""
    fused, has = te_fuse(chunks, phase, pad, decay)
    valid = has & ~pad[..., 0]
    return masked_mean((fused - expert).abs().mean(-1), valid)
