"""Training hyperparameters: per-stage schedules, optimizers, the gate curriculum, the calibration grid.

The defaults are sized for the full TRACT pipeline on the 50-demonstration default dataset within
45 minutes on the 2-core CPU (measured figures in docs/training.md); ``steps_scale`` multiplies every
stage's step count.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

from tract_core.policy.losses import ARCH_STAGES, STAGES
from tract_core.train.calibrate import CalibrationGrid
from tract_core.train.rework import ReworkFitConfig
from tract_core.train.windows import WindowConfig


@dataclass(frozen=True)
class StageSchedule:
    """One stage: steps, global batch (sequences), sequence length L, peak learning rate."""

    name: str
    steps: int
    batch_size: int
    seq_len: int
    lr: float


@dataclass(frozen=True)
class TrainConfig:
    arch: str
    seed: int = 0
    stages: tuple[StageSchedule, ...] = ()
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    warmup_frac: float = 0.05  # linear warm-up, then cosine decay to lr_min_frac · lr
    lr_min_frac: float = 0.1
    # N0 gate curriculum: gate_mix = 0 (oracle routes) for the first oracle_frac of the steps, then a
    # linear ramp to 1 (predicted soft gates) ending at ramp_end_frac, then 1
    oracle_frac: float = 0.3
    ramp_end_frac: float = 0.7
    shift_pixels: int = 4  # random-shift augmentation of every training stage (train/augment.py)
    log_every: int = 10
    ckpt_every: int = 250
    window: WindowConfig = field(default_factory=WindowConfig)
    calibration: CalibrationGrid = field(default_factory=CalibrationGrid)
    rework_fit: ReworkFitConfig = field(default_factory=ReworkFitConfig)  # "ink" evidence only
    replay_chunk: int = 256  # ticks per batched forward pass of the calibration replay

    def __post_init__(self) -> None:
        names = tuple(s.name for s in self.stages)
        if names != ARCH_STAGES[self.arch]:
            raise ValueError(f"arch {self.arch!r} trains stages {ARCH_STAGES[self.arch]}, got {names}")
        if self.shift_pixels < 0:
            raise ValueError("shift_pixels must be >= 0")
        if not 0.0 <= self.oracle_frac <= self.ramp_end_frac <= 1.0:
            raise ValueError("need 0 <= oracle_frac <= ramp_end_frac <= 1")

    def stage(self, name: str) -> StageSchedule:
        return next(s for s in self.stages if s.name == name)

    def gate_mix(self, stage: str, step: int) -> float:
        """Oracle-to-predicted gate mix of ``stage`` at ``step`` (N0's curriculum; 1 elsewhere)."""
        if stage != "N0":
            return 1.0
        n = self.stage(stage).steps
        a, b = self.oracle_frac * n, self.ramp_end_frac * n
        if step < a:
            return 0.0
        if step >= b:
            return 1.0
        return (step - a) / (b - a)

    def lr(self, stage: str, step: int) -> float:
        s = self.stage(stage)
        warm = max(1, round(self.warmup_frac * s.steps))
        if step < warm:
            return s.lr * (step + 1) / warm
        progress = (step - warm) / max(1, s.steps - warm)
        return s.lr * (self.lr_min_frac + (1 - self.lr_min_frac) * 0.5 * (1 + math.cos(math.pi * progress)))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["window"]["cameras"] = list(self.window.cameras)
        for k, v in d["calibration"].items():
            if isinstance(v, tuple):
                d["calibration"][k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        if set(d) - known:
            raise ValueError(f"unknown TrainConfig keys {sorted(set(d) - known)}")
        d = dict(d)
        if "stages" in d:
            d["stages"] = tuple(StageSchedule(**s) for s in d["stages"])
        if "window" in d:
            w = dict(d["window"])
            w["cameras"] = tuple(w.get("cameras", WindowConfig.cameras))
            d["window"] = WindowConfig(**w)
        if "rework_fit" in d:
            d["rework_fit"] = ReworkFitConfig(**d["rework_fit"])
        if "calibration" in d:
            d["calibration"] = CalibrationGrid(
                **{k: tuple(v) if isinstance(v, list) else v for k, v in d["calibration"].items()}
            )
        return cls(**d)


# Default schedules (global batch, L, lr, steps at steps_scale = 1). Sizing: docs/training.md.
_DEFAULTS: dict[str, StageSchedule] = {
    "N0": StageSchedule("N0", 5000, 32, 1, 3e-4),
    "N1": StageSchedule("N1", 300, 8, 6, 1e-4),
    "N2": StageSchedule("N2", 300, 8, 6, 1e-4),
    "N3": StageSchedule("N3", 300, 8, 6, 1e-4),
    "manager": StageSchedule("manager", 6000, 8, 8, 1e-3),
}


def default_train_config(arch: str, seed: int = 0, steps_scale: float = 1.0) -> TrainConfig:
    if steps_scale <= 0:
        raise ValueError("steps_scale must be positive")
    stages = tuple(
        replace(_DEFAULTS[n], steps=max(1, round(_DEFAULTS[n].steps * steps_scale)))
        for n in ARCH_STAGES[arch]
    )
    return TrainConfig(arch=arch, seed=seed, stages=stages)


def override(cfg: TrainConfig, changes: dict) -> TrainConfig:
    """``cfg`` with the keys of ``changes`` replaced.

    ``stages`` entries merge by stage name; a stage the arch does not train is skipped, so one file
    can configure every arch.
    """
    d = cfg.to_dict()
    for key, value in changes.items():
        if key == "stages":
            by_name = {s["name"]: s for s in d["stages"]}
            for name, patch in value.items():
                if name not in STAGES:
                    raise ValueError(f"unknown stage {name!r}; stages are {STAGES}")
                if name in by_name:
                    by_name[name].update(patch)
        elif isinstance(value, dict) and isinstance(d.get(key), dict):
            d[key].update(value)
        else:
            d[key] = value
    return TrainConfig.from_dict(d)
