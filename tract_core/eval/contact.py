"""Closed-loop contact table: a policy's commanded lead against the dead band under the pad.

Under compliant control the pressed pad slides only once the attractor leads it by more than the
dead band μ F_n / K (docs/task.md, "Friction model"). Over a policy's wiping ticks (oracle P3, pad
normal force ≥ ``MIN_FORCE``) this reads, from the per-tick record alone:

- μ under the pad, ``TickRecord.pad_mu``: normal-force weighted over the pad's contacts, so a
  10 × 7 cm pad straddling a 4-8 cm sticky spot reads between the spot's μ and the board's;
- the dead band μ F_n / K, with K the controller's translational stiffness;
- the lead, the horizontal distance from the TCP to its attractor;
- stuck runs: the TCP (the pad is welded to the hand) slower than ``STUCK_SPEED`` while the
  attractor moves faster, for ≥ ``MIN_STUCK_S``, and how far the lead grew before the pad moved;
- the target speed, the attractor's horizontal speed, while the pad slides and while it is held.
  Equal speeds mean targets that keep their pace whatever the pad does; a policy that reacted to a
  held pad would slow its targets (or speed them up, to push).

A tick is "on a spot" when μ under the pad exceeds the board's by more than ``SPOT_MARGIN``.
``tract bench contact`` prints :func:`contact_table`.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from tract_core.eval.trajectory import Trajectory, phase_runs
from tract_core.sim.checks import STUCK_SPEED, map_seeds, spread
from tract_core.task_graph import Phase
from tract_core.telemetry import TickRecord

MIN_FORCE = 2.0  # [N] pad pressing: the oracle's P2 -> P3 contact is 3 N
MIN_STUCK_S = 0.1  # [s] three ticks at 30 Hz
SPOT_MARGIN = 0.02  # μ above the board's: the pad touches a sticky spot


def trial_contact(records: list[TickRecord], board_mu: float, k_pos: float, tick_hz: float) -> dict:
    """One trial's wiping ticks: time on and off spots, μ, dead band, lead, and its stuck runs."""
    traj = Trajectory.from_records(records)
    wipe = (traj.oracle_phase == Phase.P3) & (traj.force >= MIN_FORCE)
    wiping_s = round(float(wipe.sum()) / tick_hz, 2)
    if wipe.sum() < 2:
        return {"wiping_s": wiping_s, "on_spot": {}, "off_spot": {}, "stuck_runs": []}
    tick, ee, att = traj.tick[wipe], traj.ee_pos[wipe, :2], traj.attractor_pos[wipe, :2]
    mu = traj.pad_mu[wipe]
    band = mu * traj.force[wipe] / k_pos
    lead = np.linalg.norm(att - ee, axis=1)
    # speeds over consecutive ticks only: a gap in the wiping ticks is a lift-off, not a move
    step = np.r_[False, np.diff(tick) == 1]
    v_ee = np.r_[0.0, np.linalg.norm(np.diff(ee, axis=0), axis=1)] * tick_hz
    v_att = np.r_[0.0, np.linalg.norm(np.diff(att, axis=0), axis=1)] * tick_hz
    stuck = step & (v_ee < STUCK_SPEED) & (v_att > STUCK_SPEED)
    sliding = step & (v_ee >= STUCK_SPEED)
    on = mu > board_mu + SPOT_MARGIN

    def spread_of(x: np.ndarray, scale: float, digits: int) -> list[float]:
        """[median, 5th, 95th percentile] of ``scale * x``."""
        return [round(scale * float(np.percentile(x, q)), digits) for q in (50, 5, 95)]

    def summary(sel: np.ndarray) -> dict:
        if not sel.any():
            return {}
        return {
            "s": round(float(sel.sum()) / tick_hz, 2),
            "mu": spread_of(mu[sel], 1, 3),
            "dead_band_cm": spread_of(band[sel], 100, 2),
            "lead_cm": spread_of(lead[sel], 100, 2),
            "lead_over_band": round(float(np.mean(lead[sel] > band[sel])), 3),
            "stuck": round(float(np.mean(stuck[sel])), 3),
            "target_speed_sliding_cm_s": spread_of(v_att[sel & sliding], 100, 2)
            if (sel & sliding).any()
            else [],
        }

    runs = []
    for held, first, last in phase_runs(stuck):
        n = last - first + 1
        if held and n / tick_hz >= MIN_STUCK_S:
            before = max(first - 1, 0)  # the lead the pad was held at: from the tick before the run
            runs.append(
                {
                    "s": round(n / tick_hz, 3),
                    "on_spot": bool(on[first : last + 1].any()),
                    "lead_cm": [round(100 * float(lead[before]), 2), round(100 * float(lead[last]), 2)],
                    "dead_band_cm": round(100 * float(band[first : last + 1].mean()), 2),
                    "target_speed_cm_s": round(100 * float(v_att[first : last + 1].mean()), 2),
                }
            )
    return {
        "wiping_s": wiping_s,
        "on_spot": summary(on),
        "off_spot": summary(~on),
        "stuck_runs": runs,
    }


def _trial(seed: int, checkpoint: Path, variant: str, friction: str, spot_raise: float) -> dict:
    from tract_core.eval.checkpoints import load_policy
    from tract_core.eval.protocol import EvalConfig
    from tract_core.sim.controller import ImpedanceGains
    from tract_core.sim.env import EnvConfig, WipeEnv
    from tract_core.sim.scene import SceneConfig

    loaded = load_policy(checkpoint)
    limit = round(EvalConfig.time_limit_s * EnvConfig().tick_hz)
    env = WipeEnv(loaded.env_config(time_limit=limit, scene=SceneConfig(patch_raise=spot_raise)))
    loop = loaded.loop(env, variant)
    loop.reset(seed=seed, friction=friction)
    records = []
    while not loop.done and not loop.info.get("tool_returned"):
        records.append(loop.tick())
    board_mu = loop.info["friction"]["board_mu"]
    row = trial_contact(records, board_mu, ImpedanceGains().k_pos, env.config.tick_hz)
    env.close()
    end = records[-1]
    return {
        "seed": seed,
        "tool_returned": bool(loop.info.get("tool_returned")),
        "dirt_left": round(float(end.dirt_remaining), 4),
        "duration_s": round(end.time_s, 2),
        **row,
    }


def contact_table(
    variant: str, seeds: list[int], friction: str, workers: int = 1, spot_raise: float = 0.0
) -> dict:
    """:func:`trial_contact` of the shipped ``variant`` on each seed (the protocol's time limit), and
    over the trials the [median, min, max] of each trial's median μ, dead band and lead.

    ``spot_raise`` [m] > 0 runs a diagnostic world outside the protocol: the spots stand that far
    above the board (``SceneConfig.patch_raise``) and carry more of the pad's load. A trial's end
    is reported as tool returned and dirt left, not judged."""
    from tract_core.eval.checkpoints import checkpoint_dir, default_checkpoint_root

    checkpoint = checkpoint_dir(default_checkpoint_root(), variant)  # an unknown variant fails here
    job = partial(_trial, checkpoint=checkpoint, variant=variant, friction=friction, spot_raise=spot_raise)
    trials = map_seeds(job, seeds, workers, variant)
    runs = [r for t in trials for r in t["stuck_runs"]]
    spot = [r for r in runs if r["on_spot"]]
    return {
        "variant": variant,
        "friction": friction,
        "seeds": [seeds[0], seeds[-1]],
        "spot_raise_mm": round(1000 * spot_raise, 3),
        "tool_returned": sum(t["tool_returned"] for t in trials),
        "dirt_left_pct": spread((100 * t["dirt_left"] for t in trials), 1),
        "on_spot_s": spread((t["on_spot"].get("s", 0.0) for t in trials), 2),
        **{
            f"{key}_{where}": spread((t[where][key][0] for t in trials if t[where]), 3)
            for where in ("on_spot", "off_spot")
            for key in ("mu", "dead_band_cm", "lead_cm")
        },
        "lead_over_band_on_spot": spread((t["on_spot"]["lead_over_band"] for t in trials if t["on_spot"]), 3),
        "stuck_runs": len(runs),
        "stuck_runs_on_spot": len(spot),
        "longest_stuck_s": max((r["s"] for r in runs), default=0.0),
        "lead_growth_while_stuck_cm": spread((r["lead_cm"][1] - r["lead_cm"][0] for r in runs), 2),
        "target_speed_while_stuck_cm_s": spread((r["target_speed_cm_s"] for r in runs), 2),
        **{
            f"target_speed_sliding_cm_s_{where}": spread(
                (
                    t[where]["target_speed_sliding_cm_s"][0]
                    for t in trials
                    if t[where].get("target_speed_sliding_cm_s")
                ),
                2,
            )
            for where in ("on_spot", "off_spot")
        },
        "trials": trials,
    }
