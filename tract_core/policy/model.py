"""TractModel: the shared encoder, one generator per arch, the Manager's heads, and their losses.

Data flow per tick (Method): M_t = Enc(views, s_t, h_exec) -> {Manager heads (h_loc, h_ep) -> phase
evidence; generator(M_t, c_t) -> chunk}. M_t never sees c_t, so the Manager can read it before the
phase is accepted. Parameters split into the nominal set (encoder, CVAE, generator) and the Manager
set (phase_heads), which never share an optimizer.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from tract_core import routing
from tract_core.policy import losses as L
from tract_core.policy.act import ActGenerator, CvaeEncoder
from tract_core.policy.config import PolicyConfig
from tract_core.policy.decoder import ChunkOutput
from tract_core.policy.encoder import ObservationEncoder
from tract_core.policy.flat import FlatGenerator
from tract_core.policy.losses import StageSpec
from tract_core.policy.norm import Normalizer
from tract_core.policy.phase_heads import PhaseHeads, PhaseLogits
from tract_core.policy.routed import RoutedGenerator


class TractModel(nn.Module):
    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.norm = Normalizer(cfg)
        self.encoder = ObservationEncoder(cfg)
        self.cvae = CvaeEncoder(cfg) if cfg.is_act else None
        if cfg.is_act:
            self.generator: nn.Module = ActGenerator(cfg)
        elif cfg.routed:
            self.generator = RoutedGenerator(cfg)
        else:
            self.generator = FlatGenerator(cfg)
        self.phase_heads = PhaseHeads(cfg) if cfg.uses_phase else None

    # -- parameter sets -------------------------------------------------------------------------
    def manager_parameters(self) -> list[nn.Parameter]:
        """A_phase, A_auth, the rework head and their private trunk (h_loc pooling, h_ep GRU, Emb)."""
        return [] if self.phase_heads is None else list(self.phase_heads.parameters())

    def nominal_parameters(self) -> list[nn.Parameter]:
        """Everything else: encoder, ACT's CVAE, the generator (frozen before Manager fitting)."""
        manager = {id(p) for p in self.manager_parameters()}
        return [p for p in self.parameters() if id(p) not in manager]

    # -- forward pieces -------------------------------------------------------------------------
    def encode(
        self,
        images: Tensor,
        state: Tensor,
        exec_hist: Tensor,
        exec_mask: Tensor,
        latent: Tensor | None = None,
    ) -> Tensor:
        """Observation memory M_t [N, T, d] (normalised inputs; ACT's latent defaults to z = 0)."""
        return self.encoder(images, state, exec_hist, exec_mask, latent)

    def decode(
        self, memory: Tensor, phase: Tensor | None, oracle_gamma: Tensor | None = None, gate_mix: float = 1.0
    ) -> ChunkOutput:
        """The chunk for accepted phases ``phase`` [N] (None for A0), with normalised 7-D ``actions``."""
        if self.cfg.is_act:
            return self.generator(memory, phase)
        if phase is None:
            raise ValueError(f"{self.cfg.arch} decodes for an accepted phase; got None")
        if self.cfg.routed:
            out = self.generator(memory, phase, oracle_gamma, gate_mix)
        else:
            out = self.generator(memory, phase)
        out.actions = self.raw_to_actions(out.raw)
        return out

    def raw_to_actions(self, raw: Tensor) -> Tensor:
        """Flat/TRACT path output (6 arm + gripper logit) -> normalised 7-D action."""
        return torch.cat([raw[..., :6], self.norm.gripper_norm(torch.sigmoid(raw[..., 6:]))], dim=-1)

    def evidence(
        self, memory: Tensor, h_ep: Tensor, prev_phase: Tensor, images: Tensor, state: Tensor
    ) -> PhaseLogits:
        """Raw phase, advance and rework logits from M_t, h_ep, c_{t-1}, the views and s_t (Eqs. 3-4)."""
        if self.phase_heads is None:
            raise ValueError("act has no phase heads")
        return self.phase_heads(self.phase_heads.local(memory), h_ep, prev_phase, images, state)

    # -- training -------------------------------------------------------------------------------
    def compute_losses(self, batch: dict[str, Tensor], stage: StageSpec) -> dict[str, Tensor]:
        """Every requested term by name, plus "total" = Σ_k w_k term_k (batch keys: docs/policy.md)."""
        cfg = self.cfg
        missing = set(stage.weights) - L.model_terms(cfg.arch, cfg.rework_evidence)
        if missing:
            named = f"arch {cfg.arch!r} (rework evidence {cfg.rework_evidence!r})"
            raise ValueError(f"{named} has no loss terms {sorted(missing)}")
        terms = self._manager_terms(batch) if stage.name == "manager" else self._nominal_terms(batch, stage)
        terms["total"] = sum(w * terms[k] for k, w in stage.weights.items())
        return terms

    def _inputs(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        return tuple(batch[k].flatten(0, 1) for k in ("images", "state", "exec_hist", "exec_mask"))

    def _nominal_terms(self, batch: dict[str, Tensor], stage: StageSpec) -> dict[str, Tensor]:
        cfg, want = self.cfg, set(stage.weights)
        B, T = batch["state"].shape[:2]
        images, state, exec_hist, exec_mask = self._inputs(batch)
        target, pad = batch["actions"].flatten(0, 1), batch["action_pad"].flatten(0, 1)
        valid = ~pad
        terms: dict[str, Tensor] = {}
        latent = None
        if self.cvae is not None:
            mu, logvar = self.cvae(state, target, pad)
            latent = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
            terms["kl"] = L.kl_standard_normal(mu, logvar)
        memory = self.encode(images, state, exec_hist, exec_mask, latent)
        phase = batch["phase"].flatten(0, 1) if cfg.uses_phase else None
        oracle = k_star = None
        if cfg.routed:
            k_star = batch["k_star"].flatten(0, 1)
            oracle = routing.hard_gate(k_star, cfg.horizon)
        out = self.decode(memory, phase, oracle, stage.gate_mix)

        if "action" in want:
            arm = slice(None) if cfg.is_act else slice(0, 6)
            terms["action"] = L.l1(out.raw[..., arm], target[..., arm], valid)
        if "grip" in want:
            terms["grip"] = L.gripper_bce(out.raw[..., 6], self.norm.gripper_raw(target[..., 6]), valid)
        if "safe" in want:
            if self.norm.box_lo is None:
                raise ValueError("L_safe needs PolicyConfig.safety_box (policy.norm.fit_safety_box)")
            terms["safe"] = L.safety_hinge(out.actions[..., :3], self.norm.box_lo, self.norm.box_hi, valid)
        if "sb" in want:
            y = routing.boundary_target(k_star, phase, cfg.graph, cfg.horizon)
            terms["sb"] = L.boundary_ce(out.pi_logits, y)
        if "sb_soft" in want:
            y = routing.boundary_target(k_star, phase, cfg.graph, cfg.horizon, width=cfg.soft_boundary_sigma)
            terms["sb_soft"] = L.boundary_ce(out.pi_logits, y)
        if "route" in want:
            terms["route"] = L.route_bce(out.gamma_pred, oracle, valid)
        if "alias" in want:
            nxt_phase = routing.next_phase(phase, cfg.graph)
            rows = torch.arange(len(phase), device=phase.device)
            cur = self.raw_to_actions(out.shared + out.residuals[rows, phase])
            nxt = self.raw_to_actions(out.shared + out.residuals[rows, nxt_phase])
            routed_phase = nxt_phase != phase
            terms["alias"] = L.alias_margin(
                cur, nxt, target, oracle, valid & routed_phase[:, None], cfg.alias_margin
            )
        if "chunk7d" in want:
            terms["chunk7d"] = L.l1(out.actions, target, valid)
        if want & {"overlap", "te"}:
            if T < 2:
                raise ValueError("the overlap and TE terms need sequences of L >= 2 ticks")
            chunks = out.actions.view(B, T, cfg.horizon, -1)
            if "overlap" in want:
                terms["overlap"] = L.overlap_l1(chunks, batch["phase"], batch["action_pad"])
            if "te" in want:
                expert = batch["actions"][:, :, 0]
                terms["te"] = L.te_l1(chunks, batch["phase"], batch["action_pad"], expert, cfg.te_decay)
        return terms

    def _manager_terms(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """Manager fitting on the frozen nominal encoder, run as deployed (eval mode, z = 0, no grad)."""
        heads = self.phase_heads
        if heads is None:
            raise ValueError("act has no Manager heads")
        T = batch["state"].shape[1]
        was_training = self.encoder.training
        self.encoder.eval()
        try:
            with torch.no_grad():
                memory = self.encode(*self._inputs(batch))
        finally:
            self.encoder.train(was_training)
        h_ep = heads.episode(batch["ep_lowdim"], batch["ep_len"], T).flatten(0, 1)
        images = batch["images"].flatten(0, 1)
        state = batch["state"].flatten(0, 1)
        out = heads(heads.local(memory), h_ep, batch["prev_phase"].flatten(0, 1), images, state)
        terms = {
            "phase": F.cross_entropy(out.phase, batch["phase"].flatten(0, 1)),
            "advance": F.binary_cross_entropy_with_logits(
                out.advance, batch["advance"].flatten(0, 1).float()
            ),
        }
        if out.ink is None:
            target = batch["rework"].flatten(0, 1).float()
            terms["rework"] = F.binary_cross_entropy_with_logits(out.rework, target)
        else:  # A_rw over the read ink is fitted after this stage (tract_core.train.rework)
            terms["ink"] = F.mse_loss(out.ink, batch["ink"].flatten(0, 1))
        return terms


def build_model(cfg: PolicyConfig) -> TractModel:
    return TractModel(cfg)
