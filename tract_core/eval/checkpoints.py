"""Which checkpoint each variant runs, and loading it with its fitted Manager and integrator parameters.

A checkpoint root holds one directory per policy architecture, ``<root>/<arch>/`` (``act``,
``act_phase``, ``flat``, ``tract``), each as ``tract train --out`` writes it. A0 runs ``act``, A1
``act_phase``, T_U ``flat``; T_P, T_R and T_F share ``tract``, exactly as in the paper.

A checkpoint runs only in the world it was trained on: its ``extra["world"]`` (written by
`tract train`, :func:`tract_core.world.declaration`) must name this benchmark and cameras this
scene has. Any scene may be run (Table I runs fixed-scene checkpoints on the randomized scene too).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from tract_core.errors import UsageError
from tract_core.integrator import IntegratorConfig
from tract_core.manager import PhaseManagerConfig
from tract_core.policy.base import Policy
from tract_core.runtime import ARCH_FOR_VARIANT, ControlLoop
from tract_core.world import BENCHMARK, CAMERAS, LEGACY_BENCHMARK

if TYPE_CHECKING:
    from tract_core.policy.config import PolicyConfig
    from tract_core.sim.env import EnvConfig


def default_checkpoint_root() -> Path:
    """The checkpoints shipped with the package: ``tract_core/checkpoints``."""
    return Path(__file__).resolve().parent.parent / "checkpoints"


def checkpoint_dir(root: str | Path, variant: str) -> Path:
    """``<root>/<arch of variant>``."""
    if variant not in ARCH_FOR_VARIANT:
        raise UsageError(f"unknown variant {variant!r}; choose from {', '.join(ARCH_FOR_VARIANT)}")
    return Path(root) / ARCH_FOR_VARIANT[variant]


def check_checkpoints(root: Path, variants: list[str]) -> None:
    """Fail before any trial starts if a variant's checkpoint (``model.safetensors``) is missing."""
    weights = [checkpoint_dir(root, v) / "model.safetensors" for v in variants]
    missing = sorted({str(w) for w in weights if not w.is_file()})
    if missing:
        raise UsageError(f"missing checkpoints: {', '.join(missing)} (see `tract train --out`)")


@dataclass
class LoadedPolicy:
    policy: Policy
    manager: PhaseManagerConfig | None  # fitted by the trainer's calibration, if any
    integrator: IntegratorConfig | None  # fitted after the freeze, if any
    path: Path
    image_size: int  # policy camera side the environment must render
    cameras: tuple[str, ...]  # the policy views the environment must render

    def env_config(self, **overrides) -> EnvConfig:
        """The environment configuration this policy sees: its camera size and views."""
        from tract_core.sim.env import EnvConfig

        return EnvConfig(image_size=self.image_size, cameras=self.cameras, **overrides)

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
    check_world(path, cfg, extra)
    manager = PhaseManagerConfig.from_dict(extra["manager"]) if "manager" in extra else None
    integrator = IntegratorConfig.from_dict(extra["integrator"]) if "integrator" in extra else None
    policy = TractPolicy(model, cfg, device)
    return LoadedPolicy(policy, manager, integrator, path, cfg.image_size, cfg.cameras)


def check_world(path: Path, cfg: PolicyConfig, extra: dict) -> None:
    """A one-line UsageError unless the checkpoint declares this benchmark and cameras this scene has."""
    world = extra.get("world") or {}
    benchmark = world.get("benchmark", LEGACY_BENCHMARK)
    if benchmark != BENCHMARK:
        what = f"checkpoint {path} was trained on benchmark {benchmark}, this is {BENCHMARK}"
        raise UsageError(f"{what}: {_retrain(path, cfg)}")
    cameras = tuple(world.get("cameras", ()))
    unknown = sorted(set(cameras) - set(CAMERAS))
    if unknown or cameras != cfg.cameras:
        raise UsageError(
            f"checkpoint {path} declares cameras {list(cameras)} for a policy of {list(cfg.cameras)}; "
            f"this scene has {list(CAMERAS)}: {_retrain(path, cfg)}"
        )


def _retrain(path: Path, cfg: PolicyConfig) -> str:
    return f"retrain it (tract train --data DIR --arch {cfg.arch} --out {path})"
