"""Privileged phase oracle: reads simulator state, never a policy input.

Used for labelling checks, evaluation and teleop suggestions. It is stateful over the episode:
P2 (approach, before contact) and P4 (after wiping) look alike in a single frame, and what tells
them apart is whether the pad has wiped since the last P2. Transitions (thresholds in
:class:`OracleConfig`):

    P0 -> P1  fingers commanded closed with the TCP within ``near_grasp`` of the handle's grasp point
    P1 -> P2  tool grasped and lifted ``lift`` above its resting height
    P2 -> P3  pad pressing on the board with F_n >= ``contact_force``
    P3 -> P4  pad off the board (F_n < ``release_force`` and ``liftoff`` above it)
    P4 -> P2  (rework) after rising ``inspect`` above the board, the pad descends over the board and
              comes back below ``approach``
    P4 -> P5  the grasped tool comes within ``near_holder`` of the holder (horizontally)
"""

from __future__ import annotations

from dataclasses import dataclass

from tract_core.task_graph import Phase


@dataclass(frozen=True)
class SimFacts:
    """What the oracle reads each tick (computed by the env from MuJoCo state)."""

    tcp_to_grasp: float  # [m] TCP distance to the handle grasp point
    closing: bool  # gripper commanded closed
    grasped: bool
    tool_lift: float  # [m] tool height above its resting height
    pad_force: float  # [N] pad normal force on the board
    pad_height: float  # [m] lowest pad-bottom corner above the board top
    pad_vz: float  # [m/s] tool vertical velocity
    over_board: bool  # pad centre above the board (with a margin)
    to_holder: float  # [m] horizontal distance of the pad centre from its resting pose


@dataclass(frozen=True)
class OracleConfig:
    near_grasp: float = 0.02
    lift: float = 0.08
    contact_force: float = 3.0
    release_force: float = 0.5
    liftoff: float = 0.01
    inspect: float = 0.04
    approach: float = 0.03
    descend_speed: float = 0.02
    near_holder: float = 0.12


class PhaseOracle:
    def __init__(self, config: OracleConfig | None = None) -> None:
        self.config = config or OracleConfig()
        self.reset()

    def reset(self) -> None:
        self.phase = Phase.P0
        self._inspected = False

    def update(self, f: SimFacts) -> Phase:
        c, p = self.config, self.phase
        nxt = p
        if p == Phase.P0 and (f.grasped or (f.closing and f.tcp_to_grasp < c.near_grasp)):
            nxt = Phase.P1
        elif p == Phase.P1 and f.grasped and f.tool_lift > c.lift:
            nxt = Phase.P2
        elif p == Phase.P2 and f.over_board and f.pad_force >= c.contact_force:
            nxt = Phase.P3
        elif p == Phase.P3 and f.pad_force < c.release_force and f.pad_height > c.liftoff:
            nxt = Phase.P4
            self._inspected = False
        elif p == Phase.P4:
            self._inspected |= f.pad_height > c.inspect
            if f.grasped and f.to_holder < c.near_holder:
                nxt = Phase.P5
            elif (
                self._inspected and f.over_board and f.pad_height < c.approach and f.pad_vz < -c.descend_speed
            ):
                nxt = Phase.P2
        self.phase = Phase(nxt)
        return self.phase
