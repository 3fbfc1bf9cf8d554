"""TractPolicy: a TractModel behind the runtime Policy protocol (tract_core.policy.base.Policy).

It owns what training does not see: normalising raw observations with the dataset statistics,
carrying h_ep from tick to tick with the same GRU the training unrolls, keeping the last M_t
between ``observe`` and ``generate``, the device, and running each tick through the frozen
TorchScript graphs of tract_core.policy.inference (built once, at construction).
``observe`` must be called exactly once per control tick, since each call advances h_ep by one tick.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from tract_core.policy.base import Chunk, PhaseEvidence
from tract_core.policy.checkpoint import load_checkpoint
from tract_core.policy.config import PolicyConfig
from tract_core.policy.inference import trace_tick
from tract_core.policy.model import TractModel
from tract_core.spaces import ACTION_DIM

CPU_THREADS = 1
"""Intra-op threads on CPU. A batch-1 tick is a chain of small kernels that a second thread does
not speed up (docs/policy.md has the measurement), and the simulator needs the other core."""


def resolve_device(device: str | torch.device) -> torch.device:
    """``auto`` -> CUDA when present, else CPU."""
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


class TractPolicy:
    def __init__(
        self,
        model: TractModel,
        cfg: PolicyConfig,
        device: str | torch.device = "auto",
        threads: int | None = None,
    ) -> None:
        self.device = resolve_device(device)
        if self.device.type == "cpu":
            torch.set_num_threads(threads or CPU_THREADS)
        self.model = model.to(self.device).eval()
        self._graphs = trace_tick(self.model, self.device)
        self._h0 = torch.zeros(1, 1, cfg.manager_dim, device=self.device)
        self.cfg = cfg
        self.horizon = cfg.horizon
        self.uses_phase = cfg.uses_phase
        self.routed = cfg.routed
        self._memory: torch.Tensor | None = None
        self._h_ep: torch.Tensor | None = None
        norm = self.model.norm
        self._state_mean, self._state_std = norm.state_mean.cpu().numpy(), norm.state_std.cpu().numpy()
        self._action_mean, self._action_std = norm.action_mean.cpu().numpy(), norm.action_std.cpu().numpy()

    @classmethod
    def from_checkpoint(cls, directory: str | Path, device: str | torch.device = "auto") -> TractPolicy:
        model, cfg, _ = load_checkpoint(directory)
        return cls(model, cfg, device)

    def reset(self) -> None:
        """Start of an episode: h_ep restarts from zero and no observation is held."""
        self._memory = None
        self._h_ep = None

    def _lowdim(self, obs: dict, exec_history: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Normalised state [13], h_exec [K, 7] (oldest first, zeros where missing) and its mask [K].

        Normalised in numpy float32, as the trainer's windows are; a batch-1 tick is cheaper this way
        than as a chain of tiny torch ops.
        """
        K = self.cfg.exec_len
        state = (np.asarray(obs["agent_pos"], dtype=np.float32) - self._state_mean) / self._state_std
        recent = np.asarray(exec_history, dtype=np.float32).reshape(-1, ACTION_DIM)[-K:]
        hist = np.zeros((K, ACTION_DIM), np.float32)
        mask = np.zeros(K, bool)
        if len(recent):
            hist[K - len(recent) :] = (recent - self._action_mean) / self._action_std
            mask[K - len(recent) :] = True
        return state, hist, mask

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(x)[None].to(self.device)

    @torch.inference_mode()
    def observe(self, obs: dict, exec_history: np.ndarray, prev_phase: int | None) -> PhaseEvidence | None:
        """Encode M_t; for phase-aware archs advance h_ep by this tick and return the phase evidence.

        ``obs`` is WipeEnv's observation dict, ``exec_history`` the strictly past executed commands
        [n, 7] oldest first (n may be 0), ``prev_phase`` the accepted c_{t-1} (None -> initial phase).
        """
        s = self.cfg.image_size
        views = [obs["pixels"][cam] for cam in self.cfg.cameras]
        for cam, im in zip(self.cfg.cameras, views, strict=True):
            if im.shape != (s, s, 3):
                raise ValueError(f"camera {cam!r} gave {im.shape}, the policy expects ({s}, {s}, 3)")
        images = self._tensor(np.stack(views).transpose(0, 3, 1, 2))
        state, hist, mask = self._lowdim(obs, exec_history)
        self._memory = self._graphs.encode(
            images, self._tensor(state), self._tensor(hist), self._tensor(mask)
        )
        if self._graphs.evidence is None:
            return None
        # (s_t, a^exec_{t-1}); hist[-1] is the zero command at the episode start, as in training
        x = self._tensor(np.concatenate([state, hist[-1]]))
        h = self._h_ep if self._h_ep is not None else self._h0
        prev = self.cfg.graph.initial if prev_phase is None else int(prev_phase)
        prev_t = torch.tensor([prev], device=self.device)
        self._h_ep, out = self._graphs.evidence(self._memory, x, h, prev_t, images)
        out = out.float().cpu().numpy()
        logits = out[:-2]
        return PhaseEvidence(
            raw_logits=logits, raw_phase=int(logits.argmax()), p_adv=float(out[-2]), e_rw=float(out[-1])
        )

    @torch.inference_mode()
    def generate(self, phase: int | None) -> Chunk:
        """Decode the chunk of the last observation for accepted phase ``phase`` (ignored by A0)."""
        if self._memory is None:
            raise RuntimeError("generate() needs an observe() of this tick first")
        if self.uses_phase and phase is None:
            raise ValueError(f"{self.cfg.arch} generates for an accepted phase; got None")
        ph = torch.tensor([int(phase) if self.uses_phase else 0], device=self.device)
        out = [t.double().cpu().numpy() for t in self._graphs.decode(self._memory, ph)]
        if len(out) == 1:
            return Chunk(actions=out[0], gamma=None, pi=None)
        actions, gamma, pi = out
        return Chunk(actions=actions, gamma=gamma, pi=pi)
