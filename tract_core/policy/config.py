"""Hyperparameters of every policy arch, JSON round-trippable into a checkpoint's config.json."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from tract_core.ensemble import ACT_COEFF
from tract_core.task_graph import WIPING_GRAPH, TaskGraph
from tract_core.world import CAMERAS

ARCHS: tuple[str, ...] = ("act", "act_phase", "flat", "tract")
REWORK_EVIDENCE: tuple[str, ...] = ("ink", "trunk")
MANAGER_FIELDS: tuple[str, ...] = ("manager_dim", "prev_emb_dim", "rework_evidence")
"""The fields that shape only the Manager's parameters: free to change when the nominal stages are kept."""
"""A0 ACT, A1 ACT + current phase, T_U flat phase-conditioned chunk, routed TRACT (T_P/T_R/T_F)."""


@dataclass
class PolicyConfig:
    """Sizes are chosen for a batch-1 control tick of <= 5 ms on a 2-core CPU (docs/policy.md)."""

    arch: str = "tract"
    horizon: int = 30  # H queries on the 30 Hz grid
    exec_len: int = 10  # K strictly past executed commands in h_exec
    image_size: int = 64
    cameras: tuple[str, ...] = CAMERAS  # every policy view of the world (tract_core.world)
    graph: TaskGraph = WIPING_GRAPH
    # shared trunk
    d_model: int = 128
    n_heads: int = 4
    ffn_dim: int = 256
    enc_layers: int = 2
    dec_layers: int = 1
    dropout: float = 0.1
    cnn_channels: tuple[int, ...] = (32, 64)  # patchify stem and one stride-2 conv, then one to d_model
    head_hidden: int = 128  # H_shared (and the flat action path before capacity matching)
    # ACT's CVAE (train only)
    latent_dim: int = 32
    vae_layers: int = 2
    # Manager trunk and heads (Eqs. 3-4)
    manager_dim: int = 64
    prev_emb_dim: int = 16
    rework_evidence: str = "trunk"  # what A_rw reads: "trunk" (h_loc, h_ep) or "ink" (policy.phase_heads)
    # loss shapes (the weights live in losses.StageSpec)
    soft_boundary_sigma: float = 1.5  # queries; width of the soft boundary target y_t(k)
    alias_margin: float = 0.1  # normalised-L1 margin of the strict-alias term
    te_decay: float = ACT_COEFF  # ACT's temporal-ensemble m: w_i = exp(-m i), i = 0 the oldest chunk
    # data-derived, filled by the trainer (tract_core.train.stats.NormStats.to_dict() / fit_safety_box)
    norm: dict | None = None
    safety_box: dict | None = None  # {"lo": [x, y, z], "hi": [x, y, z]} attractor bounds, metres

    def __post_init__(self) -> None:
        if self.arch not in ARCHS:
            raise ValueError(f"arch must be one of {ARCHS}, got {self.arch!r}")
        if self.image_size % 16:
            raise ValueError("image_size must be a multiple of 16 (stride 4, then two stride-2 convs)")
        if self.rework_evidence not in REWORK_EVIDENCE:
            raise ValueError(f"rework_evidence must be one of {REWORK_EVIDENCE}: {self.rework_evidence!r}")
        if self.uses_phase and self.rework_evidence == "ink" and "overhead" not in self.cameras:
            raise ValueError('rework_evidence "ink" reads the overhead view; add it to cameras')
        if len(self.cnn_channels) != 2:
            raise ValueError("cnn_channels lists the two hidden conv widths")
        self.cameras = tuple(self.cameras)
        self.cnn_channels = tuple(self.cnn_channels)
        if isinstance(self.graph, dict):
            self.graph = TaskGraph.from_dict(self.graph)

    @property
    def num_phases(self) -> int:
        return self.graph.num_phases

    @property
    def uses_phase(self) -> bool:
        """Every arch but A0 takes the accepted phase and carries the Manager's heads."""
        return self.arch != "act"

    @property
    def routed(self) -> bool:
        return self.arch == "tract"

    @property
    def is_act(self) -> bool:
        return self.arch in ("act", "act_phase")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["graph"] = self.graph.to_dict()
        d["cameras"] = list(self.cameras)
        d["cnn_channels"] = list(self.cnn_channels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PolicyConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown PolicyConfig keys {sorted(unknown)}")
        return cls(**d)
