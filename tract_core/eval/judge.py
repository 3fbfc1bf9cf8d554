"""The evaluation's judgement of one run, fed tick by tick: when it ends, and how it ended.

:class:`TrialJudge` is what :func:`~tract_core.eval.trial.run_trial` and the dashboard's session
both use, so a run watched live ends, and is judged, exactly as an evaluation trial:

- :meth:`TrialJudge.update` takes each TickRecord and returns the end reason once the trial is
  over: the loop stopped (``time_limit``, ``diverged``, ``terminated``), the stall criterion fired
  (``stall``, :mod:`tract_core.eval.stall`) or the environment reported the tool returned
  (``completed``);
- :meth:`TrialJudge.verdict` then gives the :class:`Verdict`: full-sequence success and its first
  failed condition (:func:`~tract_core.eval.sequence.judge_sequence`), the paper's wipe completion
  from the start and end board images, the oracle phase sequence and the tool's final rest error.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tract_core.eval.sequence import COMPLETED, SuccessConfig, judge_sequence
from tract_core.eval.stall import Stall, StallConfig, StallDetector
from tract_core.eval.trajectory import Trajectory
from tract_core.task_graph import Phase
from tract_core.telemetry import TickRecord
from tract_core.wipe_metric import wipe_completion

# One line per end reason or failed condition, for people (the status line, the rerun event).
REASONS = {
    COMPLETED: "tool returned",
    "time_limit": "time limit",
    "stall": "stall",
    "diverged": "simulation diverged",
    "terminated": "episode terminated",
    "order": "illegal phase sequence",
    "tool_held": "tool dropped while carried",
    "dirt": "dirt left",
}
SEATED_MM = 15.0  # the horizontal bound of WipeEnv._tool_returned


@dataclass(frozen=True)
class Verdict:
    """How one run ended, as the evaluation judges it."""

    success: bool
    end_reason: str  # why the run stopped (COMPLETED, stall, time_limit, diverged, ...)
    failure: str | None  # None on success, else the end reason or the first failed condition
    phases: tuple[int, ...]  # oracle phase sequence, run-length encoded
    reworks: int
    wipe_completion: float | None  # [%] from the board images; None when undefined (no marker)
    dirt_remaining: float  # fraction of the initial marker texels left (privileged)
    tool_xy_error_mm: float  # tool's final horizontal distance from its rest pose in the holder
    tool_z_error_mm: float
    duration_s: float
    ticks: int
    stall: Stall | None = None

    @property
    def seated(self) -> bool:
        return self.tool_xy_error_mm < SEATED_MM

    def summary(self) -> str:
        """One line: ``failure · time limit, tool not seated (42 mm off) · wiped 63.0 % · P0 P1 P2``."""
        what = "success" if self.success else "failure"
        reason = REASONS.get(self.failure or self.end_reason, self.failure or self.end_reason)
        if self.failure == "stall" and self.stall is not None:
            reason += f" ({self.stall.detail})"
        if not self.success and not self.seated:
            reason += f", tool not seated ({self.tool_xy_error_mm:.0f} mm off)"
        wiped = "wiped –" if self.wipe_completion is None else f"wiped {self.wipe_completion:.1f} %"
        phases = " ".join(Phase(p).name for p in self.phases if p >= 0) or "no phase"
        return f"{what} · {reason} · {wiped} · {phases} · {self.duration_s:.1f} s"


class TrialJudge:
    """Feed every TickRecord of one run to :meth:`update`; ask :meth:`verdict` once it ended."""

    def __init__(
        self, stall: StallConfig | None = None, success: SuccessConfig | None = None, tick_hz: float = 30.0
    ) -> None:
        self.success = success or SuccessConfig()
        self._stall = StallDetector(replace(stall or StallConfig(), tick_hz=tick_hz))
        self._dt = 1.0 / tick_hz
        self._records: list[TickRecord] = []
        self._start_board: np.ndarray | None = None
        self.stall: Stall | None = None

    def start(self, start_board: np.ndarray) -> None:
        """A new run from the board image at its first tick."""
        self._stall.reset()
        self._records.clear()
        self._start_board = start_board
        self.stall = None

    def update(self, rec: TickRecord, done: bool, done_reason: str | None, info: dict) -> str | None:
        """The end reason if the run ends with this tick, else None. A stall is also noted in
        ``rec.events`` (even on the tick the loop stopped for another reason)."""
        stall = self._stall.update(rec)
        if stall is not None:
            rec.events.append(f"stall: {stall.detail}")
        self._records.append(replace(rec, images={}))  # the frames are the env's buffers
        if done:
            return done_reason or "terminated"
        if stall is not None:
            self.stall = stall
            return "stall"
        if info.get("tool_returned", False):
            return COMPLETED
        return None

    @property
    def trajectory(self) -> Trajectory:
        return Trajectory.from_records(self._records)

    def verdict(self, end_reason: str, end_board: np.ndarray, tool_rest_error: tuple[float, ...]) -> Verdict:
        """The judgement, from why the run ended, the board image after its last tick and the
        env's ``tool_rest_error()``."""
        if self._start_board is None or not self._records:
            raise ValueError("no run to judge: call start() and update() first")
        traj = self.trajectory
        seq = judge_sequence(traj, end_reason, self.success)
        try:
            wipe = wipe_completion(self._start_board, end_board)
        except ValueError:  # no marker in the start image: undefined, never invented
            wipe = None
        return Verdict(
            success=seq.success,
            end_reason=end_reason,
            failure=seq.failure,
            phases=seq.phases,
            reworks=seq.reworks,
            wipe_completion=wipe,
            dirt_remaining=float(traj.dirt[-1]),
            tool_xy_error_mm=1e3 * tool_rest_error[0],
            tool_z_error_mm=1e3 * tool_rest_error[1],
            duration_s=float(traj.time_s[-1] + self._dt),
            ticks=len(traj),
            stall=self.stall if end_reason == "stall" else None,
        )
