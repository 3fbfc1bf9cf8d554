"""One batch-1 control tick of a TractModel as three frozen TorchScript graphs.

The eager modules are right for training, but at batch 1 a tick is ~70 small kernels and the
Python dispatch between them costs as much as the arithmetic. Tracing the three pieces a tick
runs — encode (M_t), evidence (h_ep step + Eqs. 3-4 heads) and decode (the chunk, un-normalised,
with γ and π for routed archs) — and freezing them (weights become constants, conv/bias/activation
fuse) halves each piece on the 2-core CPU (docs/policy.md has the figures). The math is the
model's own forward: :func:`trace_tick` checks each graph against eager on the example inputs, and
the tests compare them on real checkpoints.

The graphs copy the weights when traced, so they are built from a frozen (eval-mode) model and
must be rebuilt if its weights change.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from tract_core.policy.model import TractModel
from tract_core.spaces import ACTION_DIM, STATE_DIM


class _Decode(nn.Module):
    """M_t, c_t -> (actions [H, 7] in environment units, γ [H], π [H+1]) for batch 1."""

    def __init__(self, model: TractModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, memory: Tensor, phase: Tensor) -> tuple[Tensor, ...]:
        out = self.model.decode(memory, phase if self.model.cfg.uses_phase else None)
        actions = self.model.norm.unaction(out.actions[0])
        actions = torch.cat([actions[:, :6], actions[:, 6:].clamp(0.0, 1.0)], dim=-1)
        if out.gamma is None:
            return (actions,)
        return actions, out.gamma[0], torch.softmax(out.pi_logits[0], -1)


class _Evidence(nn.Module):
    """(s_t, a^exec_{t-1}), h_ep, M_t, c_{t-1}, views -> (h_ep', [phase logits, p_adv, e_rw])."""

    def __init__(self, model: TractModel) -> None:
        super().__init__()
        self.model = model

    def forward(
        self, memory: Tensor, x: Tensor, h: Tensor, prev: Tensor, images: Tensor
    ) -> tuple[Tensor, Tensor]:
        heads = self.model.phase_heads
        h = heads.step(x, h)
        ev = self.model.evidence(memory, h[0], prev, images, x[:, :STATE_DIM])
        probs = torch.sigmoid(torch.stack([ev.advance[0], ev.rework[0]]))
        return h, torch.cat([ev.phase[0], probs])


@dataclass
class TickGraphs:
    encode: torch.jit.ScriptModule  # (images u8 [1,V,3,s,s], state [1,13], hist [1,K,7], mask [1,K]) -> M_t
    decode: torch.jit.ScriptModule
    evidence: torch.jit.ScriptModule | None  # None for ACT (no phase heads)


def _freeze(module: nn.Module, inputs: tuple[Tensor, ...], device: torch.device) -> torch.jit.ScriptModule:
    with torch.no_grad(), warnings.catch_warnings():
        # constants of the task graph (routing's successor table) are meant to be baked in
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        # TorchScript is deprecated in favour of torch.compile, which needs a C++ toolchain and a
        # long compile at run time; torch is pinned, and this path is what works on a bare machine
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace(module.eval(), inputs, check_trace=False)
        frozen = torch.jit.freeze(traced)
        if device.type == "cpu":
            # oneDNN convolutions and fusions: where the CPU gain comes from
            frozen = torch.jit.optimize_for_inference(frozen)
        want, got = module(*inputs), frozen(*inputs)
    want = want if isinstance(want, tuple) else (want,)
    got = got if isinstance(got, tuple) else (got,)
    for w, g in zip(want, got, strict=True):
        if not torch.allclose(w, g, rtol=1e-4, atol=1e-4):
            raise RuntimeError(f"traced {type(module).__name__} disagrees with the eager model")
    return frozen


def trace_tick(model: TractModel, device: torch.device) -> TickGraphs:
    """Trace and freeze the tick's graphs of an eval-mode ``model`` already on ``device``."""
    cfg = model.cfg
    s, V, K = cfg.image_size, len(cfg.cameras), cfg.exec_len
    gen = torch.Generator().manual_seed(0)
    images = torch.randint(0, 256, (1, V, 3, s, s), generator=gen, dtype=torch.uint8).to(device)
    state = torch.randn(1, STATE_DIM, generator=gen).to(device)
    hist = torch.randn(1, K, ACTION_DIM, generator=gen).to(device)
    mask = torch.ones(1, K, dtype=torch.bool, device=device)
    phase = torch.tensor([min(3, cfg.num_phases - 1)], device=device)
    encode = _freeze(model.encoder, (images, state, hist, mask), device)
    with torch.no_grad():
        memory = model.encode(images, state, hist, mask)
    decode = _freeze(_Decode(model), (memory, phase), device)
    evidence = None
    if model.phase_heads is not None:
        x = torch.randn(1, STATE_DIM + ACTION_DIM, generator=gen).to(device)
        h = torch.zeros(1, 1, cfg.manager_dim, device=device)
        evidence = _freeze(_Evidence(model), (memory, x, h, phase, images), device)
    return TickGraphs(encode, decode, evidence)
