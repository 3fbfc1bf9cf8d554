"""The world a dataset is recorded in and a checkpoint is trained on: benchmark version, cameras, scenes.

MuJoCo-free, so that the policy, training and dashboard code can name the world without importing
the simulator. A dataset records its benchmark in ``meta/info.json`` (:mod:`tract_core.data.lerobot`);
a checkpoint declares its world in ``extra["world"]`` (:func:`declaration`), which loading checks
(:func:`tract_core.eval.checkpoints.load_policy`).
"""

from __future__ import annotations

from collections.abc import Iterable

from tract_core.errors import UsageError

BENCHMARK = "wipe-v4"  # protocol version of the world: scene, cameras, friction, expert, judge
# Revisions of BENCHMARK's trial protocol that change no demonstration (every demo runs in a fresh env),
# so its datasets and checkpoints stay valid; a Table I names the revision it ran under.
# wipe-v4 starts at 1 and keeps wipe-v3's revision 2 (reset's observation reports the new scene's
# contact force, not the one the last episode ended with).
PROTOCOL_REVISION = 1
LEGACY_BENCHMARK = "wipe-v1"  # what a dataset or checkpoint made before the world was recorded holds
CAMERAS: tuple[str, ...] = ("external", "wrist", "overhead")  # every policy camera the scene has
SCENES: tuple[str, ...] = ("fixed", "randomized")  # the holder pose: fixed, or jittered per seed


def parse_scene(text: str) -> str:
    """A ``--scene`` value (`tract demos`, `eval`, `serve`): one of :data:`SCENES`."""
    if text not in SCENES:
        raise UsageError(f"--scene must be {' or '.join(SCENES)}, got {text!r}")
    return text


def declaration(scenes: Iterable[str], cameras: Iterable[str], benchmark: str = BENCHMARK) -> dict:
    """A checkpoint's ``extra["world"]``: the benchmark, scenes and policy cameras it was trained on."""
    return {"benchmark": benchmark, "scenes": sorted(set(scenes)), "cameras": list(cameras)}
