"""Which checkpoint each variant runs, and loading it with its fitted Manager and integrator parameters.

A checkpoint root holds one directory per policy architecture, ``<root>/<arch>/`` (``act``,
``act_phase``, ``flat``, ``tract``), each as ``tract train --out`` writes it. A0 runs ``act``, A1
``act_phase``, T_U ``flat``; T_P, T_R and T_F share ``tract``, exactly as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tract_core.errors import UsageError
from tract_core.integrator import IntegratorConfig
from tract_core.manager import PhaseManagerConfig
from tract_core.policy.base import Policy
from tract_core.runtime import ARCH_FOR_VARIANT, ControlLoop


def default_checkpoint_root() -> Path:
    """The checkpoints shipped with the package: ``tract_core/checkpoints``."""
    return Path(__file__).resolve().parent.parent / "checkpoints"


def checkpoint_dir(root: str | Path, variant: str) -> Path:
    """``<root>/<arch of variant>``."""
    if variant not in ARCH_FOR_VARIANT:
        raise UsageError(f"unknown variant {variant!r}; choose from {', '.join(ARCH_FOR_VARIANT)}")
    return Path(root) / ARCH_FOR_VARIANT[variant]


@dataclass
class LoadedPolicy:
    policy: Policy
    manager: PhaseManagerConfig | None  # fitted by the trainer's calibration, if any
    integrator: IntegratorConfig | None  # fitted after the freeze, if any
    path: Path
    image_size: int  # policy camera side the environment must render

    def loop(self, env, variant: str) -> ControlLoop:
        """The control loop of ``variant`` over ``env`` with this checkpoint's fitted parameters."""
        return ControlLoop(
            env, self.policy, variant=variant, manager_config=self.manager, integrator_config=self.integrator
        )


def load_policy(directory: str | Path, device: str = "auto") -> LoadedPolicy:
    """A checkpoint as a runtime Policy plus the parameters stored beside its weights."""
    from tract_core.policy.checkpoint import load_checkpoint
    from tract_core.policy.runtime_policy import TractPolicy

    path = Path(directory)
    if not path.is_dir():
        raise UsageError(
            f"checkpoint directory {path} does not exist (train it with `tract train --out {path}`)"
        )
    model, cfg, extra = load_checkpoint(path)
    manager = PhaseManagerConfig.from_dict(extra["manager"]) if "manager" in extra else None
    integrator = IntegratorConfig.from_dict(extra["integrator"]) if "integrator" in extra else None
    return LoadedPolicy(TractPolicy(model, cfg, device), manager, integrator, path, cfg.image_size)
