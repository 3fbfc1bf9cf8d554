"""Random-shift image augmentation (DrQ's pad-and-crop, as Diffusion Policy and ACT variants use).

Each view of each training sequence is translated by (dy, dx) ~ U{-p..p}² pixels, with the border
pixels repeated into the gap, and the same shift holds on every tick of the sequence (a camera that
sits slightly elsewhere, not one that shakes), so the overlap and TE terms of N1-N3 compare chunks
of one consistent view. At 64 px the default p = 4 is 6 % of the frame: 2 cm of board in the
overhead view, less than the lead-in (3 cm), so placement cues survive (``TrainConfig.shift_pixels``;
0 turns it off). Deployment never shifts.
"""

from __future__ import annotations

import torch
from torch import Tensor


def random_shift(images: Tensor, pixels: int, generator: torch.Generator | None = None) -> Tensor:
    """uint8 images [B, L, V, 3, h, w] -> the same shape, view (b, v) shifted by one draw for all L."""
    if pixels <= 0:
        return images
    B, V = images.shape[0], images.shape[2]
    h, w = images.shape[-2:]
    shift = torch.randint(-pixels, pixels + 1, (2, B, V), generator=generator, device=images.device)
    rows = (torch.arange(h, device=images.device) + shift[0, ..., None]).clamp(0, h - 1)  # [B, V, h]
    cols = (torch.arange(w, device=images.device) + shift[1, ..., None]).clamp(0, w - 1)  # [B, V, w]
    x = images.permute(0, 2, 1, 3, 4, 5)  # [B, V, L, C, h, w]
    b = torch.arange(B, device=images.device)[:, None, None, None]
    v = torch.arange(V, device=images.device)[None, :, None, None]
    out = x[b, v, :, :, rows[..., :, None], cols[..., None, :]]  # [B, V, h, w, L, C]
    return out.permute(0, 4, 1, 5, 2, 3).contiguous()
