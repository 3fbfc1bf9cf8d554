"""Shared observation encoder: two RGB views, the 13-D state and h_exec -> observation memory M_t.

The paper's shared encoder "supplies observation memory to the phase predictor, boundary estimator,
and action generator" (Method, Chronological Phase Authority). M_t does not depend on the accepted
phase c_t: the Manager reads it before c_t exists, and the generators add c_t afterwards.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from tract_core.policy.config import PolicyConfig
from tract_core.spaces import ACTION_DIM, STATE_DIM


class ImageTokenizer(nn.Module):
    """A light CNN trained from scratch: a 4x4 patchify stem, then two stride-2 convolutions.

    A 64x64 view becomes a 4x4 grid of d-wide tokens (one per 16x16 pixels). Three convolutions
    instead of four stride-2 ones halve the batch-1 CPU cost; GroupNorm keeps training
    independent of the batch composition.
    """

    def __init__(self, channels: tuple[int, ...], d_model: int) -> None:
        super().__init__()
        c1, c2 = channels
        self.net = nn.Sequential(
            nn.Conv2d(3, c1, 4, stride=4),
            nn.GroupNorm(4, c1),
            nn.ReLU(),
            nn.Conv2d(c1, c2, 3, stride=2, padding=1),
            nn.GroupNorm(4, c2),
            nn.ReLU(),
            nn.Conv2d(c2, d_model, 3, stride=2, padding=1),
        )

    def forward(self, images: Tensor) -> Tensor:
        """uint8 [N, V, 3, s, s] -> [N, V, (s/16)^2, d]."""
        N, V = images.shape[:2]
        x = unit_pixels(images.flatten(0, 1))
        y = self.net(x)
        return y.flatten(2).transpose(1, 2).reshape(N, V, -1, y.shape[1])


def unit_pixels(images: Tensor) -> Tensor:
    """uint8 pixels -> float in [-1, 1], the scaling every image reader of the model uses."""
    return images.float().div_(127.5).sub_(1.0)


class ObservationEncoder(nn.Module):
    """M_t = Enc([image tokens + view/cell embeddings, state token, K h_exec tokens, (ACT latent)]).

    h_exec slot i holds a^exec_{t-K+i} (oldest first, as the trainer's windows cut it); a slot before
    the episode start is replaced by a learned "missing" token, so no attention mask is needed and
    PyTorch's fused encoder path runs at batch 1.
    """

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        d, V, K = cfg.d_model, len(cfg.cameras), cfg.exec_len
        cells = (cfg.image_size // 16) ** 2
        self.cnn = ImageTokenizer(cfg.cnn_channels, d)
        self.view_emb = nn.Parameter(torch.randn(V, 1, d) * 0.02)
        self.cell_emb = nn.Parameter(torch.randn(1, cells, d) * 0.02)
        self.state_proj = nn.Linear(STATE_DIM, d)
        self.exec_proj = nn.Linear(ACTION_DIM, d)
        self.exec_age = nn.Parameter(torch.randn(K, d) * 0.02)
        self.exec_missing = nn.Parameter(torch.randn(d) * 0.02)
        self.latent_proj = nn.Linear(cfg.latent_dim, d) if cfg.is_act else None
        layer = nn.TransformerEncoderLayer(
            d, cfg.n_heads, cfg.ffn_dim, cfg.dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(
            layer, cfg.enc_layers, norm=nn.LayerNorm(d), enable_nested_tensor=False
        )

    def forward(
        self,
        images: Tensor,
        state: Tensor,
        exec_hist: Tensor,
        exec_mask: Tensor,
        latent: Tensor | None = None,
    ) -> Tensor:
        """images uint8 [N,V,3,s,s], state [N,13], exec_hist [N,K,7], exec_mask bool [N,K] -> M_t [N,T,d].

        ``latent`` is ACT's style variable z [N, latent_dim] (zeros at inference); other archs pass None.
        """
        img = self.cnn(images) + self.view_emb + self.cell_emb
        ex = torch.where(exec_mask[..., None], self.exec_proj(exec_hist), self.exec_missing) + self.exec_age
        tokens = [img.flatten(1, 2), self.state_proj(state)[:, None], ex]
        if self.latent_proj is not None:
            if latent is None:
                latent = state.new_zeros(state.shape[0], self.latent_proj.in_features)
            tokens.append(self.latent_proj(latent)[:, None])
        return self.encoder(torch.cat(tokens, dim=1))
