"""Does a policy's reach follow the tool? The hand before the grasp against where the tool lies.

At ``HOVER_S`` = 2 s the scripted expert holds its hand over the tool's grasp point, about 10 cm
up, and has not begun the descent (it passes z ≈ 0.14 m at 2.5 s). A policy that localises the
tool from its views holds its hand there too. Over seeds whose tool pose varies (the randomised
scene moves and turns the holder by up to 2 cm and 0.25 rad), the least-squares slope of the
hand's x (or y) on the tool's is then near 1; a policy that reaches for one remembered point has
a slope near 0 and a hand that varies far less than the tool. The expert, run on the same seeds
to the same time, is the reference.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from tract_core.sim.checks import map_seeds, spread

HOVER_S = 2.0  # [s] after the reset: the expert's hand is over the tool, before the descent


def follows(hand: np.ndarray, tool: np.ndarray) -> dict:
    """Per axis: slope and correlation of ``hand`` on ``tool`` ([N, 2], m; no correlation for a hand
    that never moves), their s.d. and the [median, min, max] hand - tool offset, in mm."""
    out = {}
    for i, axis in enumerate("xy"):
        h, t = hand[:, i], tool[:, i]
        still = h.std() == 0  # the correlation is undefined, and would be a NaN in the JSON
        out[axis] = {
            "slope": round(float(np.polyfit(t, h, 1)[0]), 3),
            "corr": None if still else round(float(np.corrcoef(t, h)[0, 1]), 3),
            "hand_sd_mm": round(1000 * float(h.std()), 1),
            "tool_sd_mm": round(1000 * float(t.std()), 1),
            "offset_mm": spread(1000 * (h - t), 1),
        }
    return out


def _trial(seed: int, checkpoint: Path, variant: str, scene: str) -> dict:
    from tract_core.eval.checkpoints import load_policy
    from tract_core.sim.env import WipeEnv
    from tract_core.sim.expert import run_expert_episode

    loaded = load_policy(checkpoint)
    env = WipeEnv(loaded.env_config())
    loop = loaded.loop(env, variant)
    loop.reset(seed=seed, friction="nominal", scene=scene)
    ticks = round(HOVER_S * env.config.tick_hz)
    for _ in range(ticks):
        record = loop.tick()
    q = env.ids.tool_qpos
    tool = env.data.qpos[q : q + 2].tolist()
    env.close()
    expert = run_expert_episode(seed, scene=scene, max_ticks=ticks + 1, render=False)
    return {
        "seed": seed,
        "tool": tool,
        "policy": record.ee_pose[:2].tolist(),
        "expert": expert.state[ticks, :2].tolist(),
    }


def reach_table(checkpoint: Path, variant: str, seeds: list[int], scene: str, workers: int = 1) -> dict:
    """:func:`follows` for ``variant`` of ``checkpoint`` and for the scripted expert, on ``seeds``."""
    trials = map_seeds(
        partial(_trial, checkpoint=checkpoint, variant=variant, scene=scene), seeds, workers, variant
    )
    tool = np.array([t["tool"] for t in trials])
    return {
        "variant": variant,
        "checkpoint": str(checkpoint),
        "scene": scene,
        "seeds": [seeds[0], seeds[-1]],
        "at_s": HOVER_S,
        "policy": follows(np.array([t["policy"] for t in trials]), tool),
        "expert": follows(np.array([t["expert"] for t in trials]), tool),
        "trials": trials,
    }
