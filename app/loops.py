"""Which runs the dashboard can start: the six variants, the checkpoints it may load, the loop factory.

The API names checkpoints, never paths: a checkpoint is a directory holding ``config.json`` and
``model.safetensors`` (:mod:`tract_core.policy.checkpoint`) under one of the catalog's folders, or
one given on the command line. Without an explicit checkpoint a run takes the first one whose
policy arch is the variant's (A0 -> act, A1 -> act_phase, T_U -> flat, T_P/T_R/T_F -> tract).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from app.session import Loop, LoopFactory, RunConfig
from tract_core.errors import UsageError, read_json_object
from tract_core.runtime import ARCH_FOR_VARIANT
from tract_core.runtime import VARIANTS as _VARIANTS

VARIANTS: tuple[str, ...] = tuple(_VARIANTS)
FRICTIONS: tuple[str, ...] = ("nominal", "perturbed")
SHIPPED = Path(__file__).resolve().parent.parent / "tract_core" / "checkpoints"


@dataclass(frozen=True)
class Catalog:
    dirs: tuple[Path, ...] = (SHIPPED, Path("checkpoints"))
    named: dict[str, Path] = field(default_factory=dict)  # from --checkpoint, by directory name

    def checkpoints(self) -> dict[str, Path]:
        """name -> directory, for every checkpoint found (rescanned on each call: training adds some)."""
        found = dict(self.named)
        for root in self.dirs:
            if root.is_dir():
                for cfg in sorted(root.glob("*/config.json")):
                    if (cfg.parent / "model.safetensors").is_file():
                        found.setdefault(cfg.parent.name, cfg.parent)
        return found

    def arch(self, path: Path) -> str | None:
        """The checkpoint's policy arch, or None where its config.json does not declare one."""
        try:
            return read_arch(path)
        except UsageError:
            return None

    def resolve(self, run: RunConfig) -> Path:
        """The checkpoint directory for ``run``, or a UsageError that says what is available."""
        ckpts = self.checkpoints()
        if run.checkpoint is not None:
            if run.checkpoint not in ckpts:
                known = ", ".join(sorted(ckpts)) or "none"
                raise UsageError(f"unknown checkpoint {run.checkpoint!r} (available: {known})")
            path = ckpts[run.checkpoint]
            want, have = ARCH_FOR_VARIANT[run.variant], read_arch(path)
            if have != want:
                raise UsageError(
                    f"checkpoint {run.checkpoint!r} holds a {have} policy, {run.variant} needs {want}"
                )
            return path
        want = ARCH_FOR_VARIANT[run.variant]
        for path in ckpts.values():
            if self.arch(path) == want:
                return path
        raise UsageError(f"no {want} checkpoint for {run.variant}: train one or pass --checkpoint")


def read_arch(checkpoint: Path) -> str:
    """The policy arch that ``checkpoint/config.json`` declares, or a UsageError saying what is wrong
    with that file (read without torch, so that a bad checkpoint answers at once)."""
    config = checkpoint / "config.json"
    try:
        doc = read_json_object(config)
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{config} cannot be read: {exc}") from exc
    policy = doc.get("policy")
    arch = policy.get("arch") if isinstance(policy, dict) else None
    if not isinstance(arch, str):
        raise UsageError(f"{config} declares no policy arch (expected a string at policy.arch)")
    return arch


def control_loop_factory(catalog: Catalog) -> LoopFactory:
    """The runtime's ControlLoop for the run's variant and checkpoint (with its fitted Manager and
    integrator parameters), on a fresh WipeEnv."""

    def make(run: RunConfig) -> Loop:
        path = catalog.resolve(run)  # before importing torch: a missing checkpoint answers at once
        from tract_core.eval.checkpoints import load_policy
        from tract_core.sim.env import WipeEnv

        loaded = load_policy(path)
        return loaded.loop(WipeEnv(loaded.env_config()), run.variant)

    return make
