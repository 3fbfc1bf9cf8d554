"""Board friction as unmodeled contact dynamics (the disturbance the paper's integrator exists for).

Under compliant control the pad slides only once the spring force beats Coulomb friction, so a
tangential attractor offset dx moves the pad by about dx − μ F_n / K (NOTES). With K = 1000 N/m
and F_n ≈ 15 N the pad stops short by 4.5 mm at the nominal μ = 0.3, but by 2-4 cm on a patch of
μ = 1.5-2.5: a stroke shorter than that does not move the pad at all (a stall).

- ``nominal``: board μ = 0.30 (felt on a whiteboard), no patches. Used for demonstrations.
- ``perturbed``: board μ ~ U(0.45, 0.80) and 2-4 square patches of μ ~ U(1.5, 2.5), 4-8 cm wide,
  inside the dirt region: sticky residue, invisible to the cameras (geom group 4), flush with the
  board top. Drawn from the episode seed, so a seed reproduces the same surface.

MuJoCo combines two geoms' friction by the maximum, and the pad's own μ (0.1) is below every board
value, so the board or patch value is the contact's friction.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from tract_core.sim.scene import SceneConfig, SceneIds

CONDITIONS = ("nominal", "perturbed")


@dataclass(frozen=True)
class FrictionConfig:
    nominal_mu: float = 0.30
    perturbed_mu: tuple[float, float] = (0.45, 0.80)
    patch_mu: tuple[float, float] = (1.5, 2.5)
    n_patches: tuple[int, int] = (2, 4)  # inclusive
    patch_half: tuple[float, float] = (0.02, 0.04)  # [m], <= SceneConfig.patch_max_half
    patch_region: float = 0.09  # patch centres within +-this of the board centre [m]


def sample_friction(condition: str, rng: np.random.Generator, config: FrictionConfig | None = None) -> dict:
    """A JSON-able surface description: condition, board μ and patches (board-frame centre, half size, μ)."""
    c = config or FrictionConfig()
    if condition == "nominal":
        return {"condition": "nominal", "board_mu": c.nominal_mu, "patches": []}
    if condition != "perturbed":
        raise ValueError(f"friction must be one of {CONDITIONS}, got {condition!r}")
    n = int(rng.integers(c.n_patches[0], c.n_patches[1] + 1))
    patches = [
        {
            "center": [round(float(v), 4) for v in rng.uniform(-c.patch_region, c.patch_region, 2)],
            "half": round(float(rng.uniform(*c.patch_half)), 4),
            "mu": round(float(rng.uniform(*c.patch_mu)), 3),
        }
        for _ in range(n)
    ]
    return {
        "condition": "perturbed",
        "board_mu": round(float(rng.uniform(*c.perturbed_mu)), 3),
        "patches": patches,
    }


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
