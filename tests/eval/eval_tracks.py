"""Constructed trial trajectories: piecewise-linear TCP, command and dirt, as TickRecords at 30 Hz.

``clean_track()`` follows the scripted expert's procedure (reach, grasp, lift, transport, contact,
raster wipe, lift-off, return, release, retract); tests derive faulty trials from it segment by segment.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tract_core.sim.scene import SceneConfig
from tract_core.telemetry import TickRecord

HZ = 30.0
TOP = SceneConfig().board_thickness
BOARD = np.array(SceneConfig().board_center)
HOLDER = np.array(SceneConfig().holder_center)
DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # wxyz of the pad-down TCP (π about x)


@dataclass
class Track:
    """Append segments; each interpolates linearly from the end of the previous one."""

    ee: np.ndarray = field(default_factory=lambda: np.array([0.5, 0.0, 0.40]))
    cmd: np.ndarray = field(default_factory=lambda: np.array([0.5, 0.0, 0.40]))
    dirt: float = 1.0
    records: list[TickRecord] = field(default_factory=list)

    def seg(
        self,
        seconds: float,
        phase: int,
        ee: tuple[float, float, float] | np.ndarray | None = None,
        cmd: tuple[float, float, float] | np.ndarray | None = None,
        *,
        grasped: bool,
        grip: float,
        dirt: float | None = None,
        force: float = 0.0,
    ) -> Track:
        """``ee`` defaults to staying put; ``cmd`` defaults to following ``ee`` (perfect tracking)."""
        n = max(1, round(seconds * HZ))
        ee1 = self.ee if ee is None else np.asarray(ee, dtype=float)
        cmd1 = ee1 if cmd is None else np.asarray(cmd, dtype=float)
        d1 = self.dirt if dirt is None else dirt
        for k in range(1, n + 1):
            s = k / n
            t = len(self.records)
            command = np.r_[self.cmd + s * (cmd1 - self.cmd), 0.0, 0.0, 0.0, grip]
            self.records.append(
                TickRecord(
                    tick=t,
                    time_s=t / HZ,
                    episode=0,
                    variant="TF",
                    command=command,
                    ee_pose=np.r_[self.ee + s * (ee1 - self.ee), DOWN],
                    oracle_phase=phase,
                    dirt_remaining=self.dirt + s * (d1 - self.dirt),
                    contact_force=force,
                    grasped=grasped,
                )
            )
        self.ee, self.cmd, self.dirt = ee1, cmd1, d1
        return self


GRASP_Z = 0.074  # TCP at the handle's grasp point with the tool in the holder
CARRY = 0.07  # TCP above the pad bottom while the tool is held


def to_contact(t: Track) -> Track:
    """Reach, grasp, lift (P1 -> P2 at 3 cm), transport and descend to contact (P2 -> P3)."""
    above_holder = np.r_[HOLDER, GRASP_Z + 0.10]
    grasp = np.r_[HOLDER, GRASP_Z]
    t.seg(2.0, 0, above_holder, grasped=False, grip=0.0)
    t.seg(1.2, 0, grasp + np.array([0, 0, 0.01]), grasped=False, grip=0.0)
    t.seg(0.3, 1, grasp, grasped=False, grip=0.0)
    t.seg(0.4, 1, grasped=True, grip=1.0)
    t.seg(0.3, 1, grasp + np.array([0, 0, 0.03]), grasped=True, grip=1.0)
    t.seg(0.6, 2, grasp + np.array([0, 0, 0.12]), grasped=True, grip=1.0)
    start = np.r_[BOARD + np.array([0.0, -0.06]), TOP + CARRY + 0.06]
    t.seg(2.0, 2, start, grasped=True, grip=1.0)
    return t.seg(
        1.0, 2, np.r_[BOARD + np.array([0.0, -0.06]), TOP + CARRY], grasped=True, grip=1.0, force=1.0
    )


def wipe(t: Track, seconds: float, dirt_to: float) -> Track:
    """P3: press 1.2 cm and stroke ±6 cm in y along two columns, removing dirt down to ``dirt_to``."""
    surface = TOP + CARRY
    t.seg(
        0.3,
        3,
        cmd=np.r_[t.ee[:2], surface - 0.012],
        ee=np.r_[t.ee[:2], surface],
        grasped=True,
        grip=1.0,
        force=12.0,
    )
    legs = [(-0.03, 0.06), (-0.03, -0.06), (0.03, -0.06), (0.03, 0.06)]
    d0 = t.dirt
    for i, (dx, dy) in enumerate(legs):
        xy = BOARD + np.array([dx, dy])
        d = d0 + (dirt_to - d0) * (i + 1) / len(legs)
        t.seg(
            seconds / len(legs),
            3,
            ee=np.r_[xy, surface],
            cmd=np.r_[xy, surface - 0.012],
            grasped=True,
            grip=1.0,
            dirt=d,
            force=12.0,
        )
    return t


def lift_and_return(t: Track) -> Track:
    """P4 lift-off and inspection, P5 transport, place, release and retract."""
    t.seg(1.0, 4, t.ee + np.array([0, 0, 0.09]), grasped=True, grip=1.0)
    t.seg(0.5, 4, grasped=True, grip=1.0)
    t.seg(2.0, 5, np.r_[HOLDER, GRASP_Z + 0.12], grasped=True, grip=1.0)
    t.seg(1.0, 5, np.r_[HOLDER, GRASP_Z + 0.002], grasped=True, grip=1.0)
    t.seg(0.6, 5, grasped=False, grip=0.0)
    return t.seg(1.0, 5, np.r_[HOLDER, GRASP_Z + 0.12], grasped=False, grip=0.0)


def clean_track() -> Track:
    return lift_and_return(wipe(to_contact(Track()), 6.0, 0.02))
