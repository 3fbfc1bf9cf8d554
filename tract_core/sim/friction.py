"""Board friction as unmodeled contact dynamics (the disturbance the paper's integrator exists for).

Under compliant control the pad slides only once the spring force beats Coulomb friction, so the
pressed pad has a dead band μ F_n / K around the attractor (NOTES). The demonstrator drives it with
a lead L = 1.2-1.5 cm and pushes up to 2 cm more when it sticks (``ExpertConfig``). The ranges are
chosen from that physics (docs/task.md, "Friction"), before any training:

- Sticky spots (residue, invisible, flush with the board): μ ~ U(0.9, 1.2). At F_n ≈ 20-25 N and
  K = 1000 N/m their dead band is 1.8-3.0 cm: beyond the demonstrator's lead (the pad stops) and
  within lead + push (3.2-3.5 cm, the pad gets through when pushed).
- ``nominal`` (demonstrations): board μ = 0.30 (felt on a whiteboard, dead band 0.6-0.8 cm < L) and
  one sticky spot of 4-6 cm: every real board has one, and it is where demonstrations push.
- ``perturbed`` (seeded): board μ ~ U(0.40, 0.55) (dead band 0.8-1.4 cm: the led pad slows to a
  crawl) and 2-4 sticky spots of 4-8 cm inside the dirt region.
- ``top``: the top of the perturbed ranges (μ 0.55, four 8 cm spots at μ 1.2), for the physics-only
  precondition table.

Drawn from the episode seed's friction stream, so a seed reproduces the same surface. MuJoCo combines
two geoms' friction by the maximum, and the pad's own μ (0.1) is below every board value.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from tract_core.sim.scene import SceneConfig, SceneIds

CONDITIONS = ("nominal", "perturbed")  # the evaluation's conditions
PHYSICS_CONDITIONS = (*CONDITIONS, "top")  # plus the top of the perturbed range (precondition table)


@dataclass(frozen=True)
class FrictionConfig:
    nominal_mu: float = 0.30
    nominal_patches: tuple[int, int] = (1, 1)  # inclusive
    nominal_patch_half: tuple[float, float] = (0.02, 0.03)  # [m]
    perturbed_mu: tuple[float, float] = (0.40, 0.55)
    patch_mu: tuple[float, float] = (0.9, 1.2)
    n_patches: tuple[int, int] = (2, 4)  # inclusive
    patch_half: tuple[float, float] = (0.02, 0.04)  # [m], <= SceneConfig.patch_max_half
    patch_region: float = 0.09  # patch centres within +-this of the board centre [m]


def sample_friction(condition: str, rng: np.random.Generator, config: FrictionConfig | None = None) -> dict:
    """A JSON-able surface description: condition, board μ and patches (board-frame centre, half size, μ)."""
    c = config or FrictionConfig()
    if condition not in PHYSICS_CONDITIONS:
        raise ValueError(f"friction must be one of {PHYSICS_CONDITIONS}, got {condition!r}")
    if condition == "nominal":
        board, count, half, mu = c.nominal_mu, c.nominal_patches, c.nominal_patch_half, c.patch_mu
    elif condition == "perturbed":
        board, count, half, mu = float(rng.uniform(*c.perturbed_mu)), c.n_patches, c.patch_half, c.patch_mu
    else:
        top = c.perturbed_mu[1], (c.n_patches[1],) * 2, (c.patch_half[1],) * 2, (c.patch_mu[1],) * 2
        board, count, half, mu = top
    n = int(rng.integers(count[0], count[1] + 1))
    patches = [
        {
            "center": [round(float(v), 4) for v in rng.uniform(-c.patch_region, c.patch_region, 2)],
            "half": round(float(rng.uniform(*half)), 4),
            "mu": round(float(rng.uniform(*mu)), 3),
        }
        for _ in range(n)
    ]
    return {"condition": condition, "board_mu": round(float(board), 3), "patches": patches}


def apply_friction(model: mujoco.MjModel, ids: SceneIds, scene: SceneConfig, surface: dict) -> None:
    """Write a description into the model: board μ, and pose/size/μ of each patch (unused ones off)."""
    model.geom_friction[ids.board_geom, 0] = surface["board_mu"]
    if len(surface["patches"]) > len(ids.patch_geoms):
        raise ValueError(f"at most {len(ids.patch_geoms)} patches")
    bx, by = scene.board_center
    for i, g in enumerate(ids.patch_geoms):
        on = i < len(surface["patches"])
        model.geom_contype[g] = model.geom_conaffinity[g] = int(on)
        if on:
            p = surface["patches"][i]
            if p["half"] > scene.patch_max_half:  # the compiled size bounds the broadphase radius
                raise ValueError(f"patch half size {p['half']} exceeds {scene.patch_max_half}")
            model.geom_pos[g, :2] = (bx + p["center"][0], by + p["center"][1])
            model.geom_size[g, :2] = p["half"]
            model.geom_friction[g, 0] = p["mu"]
