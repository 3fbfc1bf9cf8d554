"""The Manager's learned evidence: local state, episode state and the phase/authority/rework heads.

    h_loc = MLP(AttnPool(sg[M_t]))                         local state from the observation memory
    h_ep  = GRU over (s_τ, a^exec_{τ-1}), τ = 0..t          episode state, causal from the start
    ℓ_t^phase = A_phase(h_loc, h_ep)                        raw phase logits, c̃_t = argmax (Eq. 3)
    p_t^adv   = σ(A_auth(h_loc, h_ep, Emb(c_{t-1})))        advance posterior (Eq. 4)
    e_t^rw    = σ(A_rw(h_loc, h_ep, Emb(c_{t-1})))          rework evidence (an input of M, Eq. 5),
                                                             PolicyConfig.rework_evidence = "trunk"
    e_t^rw    = σ(A_rw(sg[ι_t], p_t, Emb(c_{t-1})))          with rework_evidence = "ink",
    ι_t       = B(I_t^overhead)

sg[·] stops gradients: M_t belongs to the frozen nominal encoder, and every parameter here is a
Manager parameter (never in the nominal optimizer). The GRU reads only low-dimensional signals, so
training unrolls it over the whole episode prefix exactly as the runtime carries it tick by tick.

The paper leaves what e_rw reads open. The expert re-wipes when the overhead view at an inspection
shows >= 1 cm² of ink (tract_core.sim.inspection.read_ink), so the evidence is a property of one
image. Trained on the rework label alone, the "trunk" head has 26 positive inspections in 50
demonstrations and learns which episodes re-wiped, not whether the board is dirty (docs/training.md).
The "ink" design splits the two: B, a small convolutional reader of the overhead view, regresses
ι_t ≈ log(1 + visible ink [cm²]) on every frame of every demonstration (a dense target: the ink
falls from ~200 cm² to 0 over each wipe, tens of thousands of labelled frames), and A_rw maps the
stopped-gradient scalar ι_t, the end-effector position p_t (state dims 0-2, normalised) and
Emb(c_{t-1}) to e_rw with the rework label. A reading means something only when the arm is not
between the camera and the board: while the tool lifts off after a pass the overhead view reads
50-170 cm² of "ink" (the arm) whether the board is clean or not, and only from the inspection
pose, off the board, does it read the residue (1.5-4.9 cm² before the held-out re-wipes, 0.1-1.2
cm² before the returns). p_t tells A_rw which case it is in; with ι_t alone (the first "ink"
design) e_rw stayed at 0.17-0.28 on every held-out inspection. A_rw sees four numbers and the
phase, so it can learn where the reading is valid and a threshold, not recite the episodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from tract_core.policy.config import PolicyConfig
from tract_core.policy.encoder import unit_pixels
from tract_core.spaces import ACTION_DIM, STATE_DIM

EP_INPUT_DIM = STATE_DIM + ACTION_DIM
INK_POSITION = 3  # ee_x, ee_y, ee_z: the leading state dims A_rw reads beside ι_t


def _mlp(d_in: int, hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, hidden), nn.GELU(), nn.Linear(hidden, d_out))


@dataclass
class PhaseLogits:
    phase: Tensor  # [..., P] ℓ^phase
    advance: Tensor  # [...] logit of p^adv
    rework: Tensor  # [...] logit of e^rw
    ink: Tensor | None = None  # [...] ι_t, the read log(1 + visible ink [cm²]) ("ink" evidence only)


class InkReader(nn.Module):
    """B: uint8 overhead view [N, 3, s, s] -> ι [N], three stride-2 3x3 convs, mean- and max-pooled.

    Max pooling keeps a few inked pixels visible on a clean board (the 1 cm² rework threshold is
    6-14 pixels of a 64 x 64 view); mean pooling carries the amount."""

    def __init__(self, channels: tuple[int, int, int] = (16, 32, 32)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for c in channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(4, c), nn.ReLU()]
            c_in = c
        self.net = nn.Sequential(*layers)
        self.out = nn.Linear(2 * c_in, 1)

    def forward(self, image: Tensor) -> Tensor:
        y = self.net(unit_pixels(image)).flatten(2)
        return self.out(torch.cat([y.mean(-1), y.amax(-1)], -1))[..., 0]


class PhaseHeads(nn.Module):
    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        d, m, e, P = cfg.d_model, cfg.manager_dim, cfg.prev_emb_dim, cfg.num_phases
        self.pool_query = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.pool = nn.MultiheadAttention(d, cfg.n_heads, batch_first=True)
        self.local_proj = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, m), nn.GELU())
        self.gru = nn.GRU(EP_INPUT_DIM, m, batch_first=True)
        self.prev_emb = nn.Embedding(P, e)  # Emb(c_{t-1})
        self.phase_head = _mlp(2 * m, m, P)
        self.auth_head = _mlp(2 * m + e, m, 1)
        self.ink_view = cfg.cameras.index("overhead") if cfg.rework_evidence == "ink" else None
        self.ink = InkReader() if self.ink_view is not None else None
        self.rework_head = _mlp((1 + INK_POSITION if self.ink is not None else 2 * m) + e, m, 1)

    def local(self, memory: Tensor) -> Tensor:
        """h_loc [N, m] from M_t [N, T, d] (gradient stopped at M_t)."""
        memory = memory.detach()
        h, _ = self.pool(self.pool_query.expand(memory.shape[0], -1, -1), memory, memory, need_weights=False)
        return self.local_proj(h[:, 0])

    def episode(self, lowdim: Tensor, lengths: Tensor, steps: int) -> Tensor:
        """h_ep [B, steps, m] at the last ``steps`` ticks of each prefix ``lowdim`` [B, T, 20].

        ``lowdim`` is padded after ``lengths``; the GRU is causal, so that padding does not reach the
        outputs read here.
        """
        out, _ = self.gru(lowdim)
        idx = lengths[:, None] - steps + torch.arange(steps, device=lengths.device)
        return out.gather(1, idx[..., None].expand(-1, -1, out.shape[-1]))

    def step(self, x: Tensor, h: Tensor | None) -> Tensor:
        """One run-time tick of the same GRU: x [N, 20], h [1, N, m] (None at the start) -> h [1, N, m]."""
        _, h = self.gru(x[:, None], h)
        return h

    def ink_rework(self, ink: Tensor, state: Tensor, emb: Tensor) -> Tensor:
        """A_rw's logit from the read ink ι_t [N], s_t [N, 13] and Emb(c_{t-1}) [N, e] ("ink" evidence)."""
        x = torch.cat([ink.detach()[:, None], state[:, :INK_POSITION], emb], dim=-1)
        return self.rework_head(x)[..., 0]

    def forward(
        self, h_loc: Tensor, h_ep: Tensor, prev_phase: Tensor, images: Tensor, state: Tensor
    ) -> PhaseLogits:
        """Eqs. 3-4 and e_rw; ``images`` the tick's uint8 views [N, V, 3, s, s], ``state`` s_t [N, 13]."""
        x = torch.cat([h_loc, h_ep], dim=-1)
        emb = self.prev_emb(prev_phase)
        xp = torch.cat([x, emb], dim=-1)
        ink = None
        if self.ink is not None:
            ink = self.ink(images[:, self.ink_view])
            rework = self.ink_rework(ink, state, emb)
        else:
            rework = self.rework_head(xp)[..., 0]
        advance = self.auth_head(xp)[..., 0]
        return PhaseLogits(phase=self.phase_head(x), advance=advance, rework=rework, ink=ink)
