"""Helpers of the policy tests: tiny configs of every arch and toy windows cut by the trainer's builder."""

from __future__ import annotations

import numpy as np
import torch

from tract_core.policy.config import PolicyConfig
from tract_core.policy.synthetic import draw_batch

TINY = {
    "d_model": 32,
    "n_heads": 2,
    "ffn_dim": 64,
    "enc_layers": 1,
    "dec_layers": 1,
    "cnn_channels": (8, 16),
    "head_hidden": 32,
    "latent_dim": 8,
    "vae_layers": 1,
    "manager_dim": 16,
    "prev_emb_dim": 4,
    "horizon": 10,
    "exec_len": 4,
    "image_size": 32,
    "dropout": 0.0,
}


def tiny_config(arch: str, **overrides: object) -> PolicyConfig:
    return PolicyConfig(arch=arch, **{**TINY, **overrides})


def batch_of(data, batch: int, seq_len: int, seed: int = 0) -> dict[str, torch.Tensor]:
    return draw_batch(data, batch, seq_len, np.random.default_rng(seed))
