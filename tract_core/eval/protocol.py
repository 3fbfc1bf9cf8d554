"""The evaluation protocol: which trials run, and the criteria every variant is held to.

Trial i of a condition uses episode seed S + i for every variant, so all variants meet the same
tool and holder placement, marker pattern and friction draw (``WipeEnv.reset`` draws all of them
from the seed) in the same scene (fixed or randomized holder pose), the same time limit and the
same stall criterion.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tract_core.errors import UsageError
from tract_core.eval.reviewer import ReviewConfig
from tract_core.eval.sequence import SuccessConfig
from tract_core.eval.stall import StallConfig
from tract_core.runtime import VARIANTS
from tract_core.sim.friction import CONDITIONS

VALIDATION_SEED = 1000  # seeds 1000-1999: closed-loop checks while developing (the eval default)
TEST_SEED = 2000  # seeds 2000-2999: the reported tables, looked at by no choice


@dataclass(frozen=True)
class EvalConfig:
    time_limit_s: float = 60.0  # 2.2x the scripted expert's ~27 s episode
    stall: StallConfig = field(default_factory=StallConfig)
    success: SuccessConfig = field(default_factory=SuccessConfig)
    review: ReviewConfig = field(default_factory=ReviewConfig)
    record: bool = True  # one .rrd per trial


@dataclass(frozen=True)
class TrialSpec:
    variant: str
    friction: str
    seed: int
    scene: str = "fixed"  # the scene it runs in, whichever the checkpoint was trained on

    @property
    def trial_id(self) -> str:
        scene = "" if self.scene == "fixed" else f"_{self.scene}"
        return f"{self.variant}_{self.friction}{scene}_{self.seed:04d}"


def parse_variants(text: str) -> list[str]:
    """``"A0,TF"`` -> ["A0", "TF"]; T_P-style spellings are accepted."""
    names = [v.strip().upper().replace("_", "") for v in text.split(",") if v.strip()]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown or not names:
        raise UsageError(f"unknown variant(s) {unknown or text!r}; choose from {','.join(VARIANTS)}")
    if len(set(names)) != len(names):
        raise UsageError(f"variant listed twice in {text!r}")
    return names


def parse_friction(text: str) -> list[str]:
    """``nominal``, ``perturbed`` or ``both``."""
    if text == "both":
        return list(CONDITIONS)
    if text not in CONDITIONS:
        raise UsageError(f"--friction must be nominal, perturbed or both, got {text!r}")
    return [text]


def trial_specs(
    variants: list[str], frictions: list[str], trials: int, seed: int, scene: str = "fixed"
) -> list[TrialSpec]:
    """Every (condition, seed, variant) once in ``scene``, seeds S..S+trials-1, variants interleaved
    seed by seed."""
    if trials < 1:
        raise UsageError(f"--trials must be at least 1, got {trials}")
    if seed < 0:
        raise UsageError(f"--seed must be non-negative, got {seed}")
    return [TrialSpec(v, f, seed + i, scene) for f in frictions for i in range(trials) for v in variants]
