"""Mouse teleoperation of the wiping task and the demonstration recorder (issue 7).

:class:`TeleopLoop` is a control loop like the runtime's ``ControlLoop`` over the same
:class:`~tract_core.sim.env.WipeEnv` (one 30 Hz tick = 33-34 steps of the 1 kHz impedance controller),
but its attractor follows an operator's target pose p*, R* (a gizmo, hold buttons, hotkeys) at a
bounded speed::

    p_{t+1} = p_t + clip_{v_max / f}(Π_box(p*) - p_t)
    R_{t+1} = R_t Exp(clip_{ω_max / f}(Log(R_tᵀ R*)))

where clip_r scales a vector down to norm r, Π_box is the workspace box and f the tick rate. While
the orientation is locked, R* is replaced by the pad-down orientation with the same heading,
Rz(ψ) R_ref (tilt removed, yaw kept: the handle and the pad are placed by yaw, as the expert does).
Each clamp that acts is reported, with the env's own clamps, in ``clamps``.

:class:`EpisodeRecorder` holds one demonstration in memory: frame t is the observation at tick t and
the action commanded at tick t (as ``tract demos`` records), with the operator's phase label and the
privileged oracle's phase. Labels only move along edges of the task graph, L(c) = {c, n(c)} ∪ R(c)
(Eq. 5): "next phase" takes n(c), "re-wipe" the rework edge P4 -> P2; anything else is refused with
the reason. Before saving, the labels of a frame range can be corrected; the whole sequence is
checked again. Nothing reaches the disk before :meth:`TeleopLoop.save`, which appends through
``LeRobotWriter``'s atomic transaction, so a process killed mid-episode loses that episode only.

Threads: ``reset`` and ``tick`` run on the sim thread (the one whose GL context renders); every other
method may be called from any thread (GUI, API) and takes effect at the next tick.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from itertools import pairwise
from pathlib import Path

import numpy as np
from mink.lie import SO3

from tract_core.data.episode import Episode
from tract_core.data.lerobot import LeRobotWriter, phase_runs, rework_count
from tract_core.sim.env import WipeEnv
from tract_core.spaces import R_REF, rotvec_from_matrix
from tract_core.task_graph import WIPING_GRAPH, TaskGraph
from tract_core.telemetry import TickRecord
from tract_core.wipe_metric import wipe_completion
from tract_core.world import BENCHMARK

TELEOP = "teleop"  # the run variant name under which the dashboard's session drives this loop


class Refused(ValueError):
    """A teleop request that the recorder's state or the task graph does not allow; says why."""


class RecState(StrEnum):
    IDLE = "idle"  # nothing recorded
    ARMED = "armed"  # the next reset starts a recording
    RECORDING = "recording"
    STOPPED = "stopped"  # an episode waits to be saved, discarded or re-recorded
    SAVING = "saving"


@dataclass(frozen=True)
class TeleopConfig:
    max_speed: float = 0.30  # [m/s] attractor speed limit (the scripted expert moves at 0.18-0.28 m/s)
    max_turn: float = 1.5  # [rad/s] attractor turn-rate limit
    workspace_lo: tuple[float, float, float] | None = None  # attractor box [m]; None: the env's box
    workspace_hi: tuple[float, float, float] | None = None
    max_seconds: float = 180.0  # a recording stops itself after this long (~25 kB of images per frame)
    end_timeout: float = 10.0  # [s] save() waits this long for the sim thread to finish a stopped episode


def pad_down(R: np.ndarray) -> np.ndarray:
    """The pad-down orientation with the heading of R: Rz(ψ) R_ref, ψ = atan2(R₁₀, R₀₀)."""
    psi = float(np.arctan2(R[1, 0], R[0, 0]))
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_REF


def first_illegal(labels: Sequence[int] | np.ndarray, graph: TaskGraph = WIPING_GRAPH) -> str | None:
    """Why a framewise label sequence breaks the task graph, or None when it is legal."""
    runs = phase_runs(np.asarray(labels, dtype=np.int64))
    names = graph.names
    if runs and runs[0] != graph.initial:
        return f"an episode starts in {names[graph.initial]}, not {names[runs[0]]}"
    for a, b in pairwise(runs):
        if not graph.is_legal(a, b):
            legal = ", ".join(names[c] for c in sorted(graph.legal(a)))
            return f"{names[a]} -> {names[b]} is not an edge of the task graph (from {names[a]}: {legal})"
    return None


@dataclass
class EpisodeRecorder:
    """One demonstration in memory: frames, per-frame labels and oracle phases. Not thread-safe."""

    graph: TaskGraph = WIPING_GRAPH
    max_frames: int = 5400
    state: RecState = RecState.IDLE
    label: int = 0  # the label of the frames recorded from now on
    seed: int | None = None
    condition: str | None = None
    images: dict[str, list[np.ndarray]] = field(default_factory=dict)
    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    labels: list[int] = field(default_factory=list)
    oracle: list[int] = field(default_factory=list)
    start_board: np.ndarray | None = None
    end_board: np.ndarray | None = None
    end_info: dict = field(default_factory=dict)

    def clear(self) -> None:
        self.state = RecState.IDLE
        self.label = self.graph.initial
        self.seed = self.condition = None
        self.images, self.states, self.actions, self.labels, self.oracle = {}, [], [], [], []
        self.start_board = self.end_board = None
        self.end_info = {}

    def start(self, seed: int | None, condition: str, start_board: np.ndarray) -> None:
        self.clear()
        self.state = RecState.RECORDING
        self.seed, self.condition, self.start_board = seed, condition, start_board

    def add(self, obs: dict, action: np.ndarray, oracle: int) -> bool:
        """Append frame t (observation at tick t, action commanded at tick t); True once full."""
        for name, image in obs["pixels"].items():
            self.images.setdefault(name, []).append(image)
        self.states.append(np.asarray(obs["agent_pos"], dtype=np.float32))
        self.actions.append(np.asarray(action, dtype=np.float32))
        self.labels.append(self.label)
        self.oracle.append(int(oracle))
        return len(self.labels) >= self.max_frames

    # ---------------------------------------------------------------- labels
    def set_label(self, phase: int, what: str = "label") -> int:
        """Label the frames recorded from now on ``phase``; returns the previous label."""
        names = self.graph.names
        if self.state is not RecState.RECORDING:
            raise Refused(f"{what} refused: not recording")
        if not 0 <= phase < self.graph.num_phases:
            raise Refused(f"{what} refused: no phase {phase}")
        reason = first_illegal([*self.labels, phase], self.graph)
        if reason is not None:
            unused = self.labels and self.labels[-1] != self.label
            empty = f" ({names[self.label]} has no recorded frame yet)" if unused else ""
            raise Refused(f"{what} refused: {reason}{empty}")
        prev, self.label = self.label, phase
        return prev

    def next_phase(self) -> int:
        nxt = self.graph.successor(self.label)
        if nxt is None:
            raise Refused(f"next phase refused: {self.graph.names[self.label]} is the last phase")
        self.set_label(nxt, "next phase")
        return nxt

    def rewipe(self) -> int:
        """Take the registered rework edge from the current label (P4 -> P2 in the wiping graph)."""
        targets = self.graph.rework[self.label]
        if not targets:
            names = self.graph.names
            edges = ", ".join(f"{names[a]} -> {names[b]}" for a, r in enumerate(self.graph.rework) for b in r)
            raise Refused(
                f"re-wipe refused: {names[self.label]} has no rework edge (the task graph has {edges})"
            )
        self.set_label(targets[0], "re-wipe")
        return targets[0]

    def relabel(self, start: int, stop: int, phase: int) -> None:
        """Correct the labels of frames [start, stop) of a stopped episode to ``phase``."""
        if self.state is not RecState.STOPPED:
            raise Refused("relabel refused: stop the recording first")
        if not 0 <= start < stop <= len(self.labels):
            raise Refused(f"relabel refused: frames [{start}, {stop}) are not in 0..{len(self.labels)}")
        if not 0 <= phase < self.graph.num_phases:
            raise Refused(f"relabel refused: no phase {phase}")
        new = list(self.labels)
        new[start:stop] = [phase] * (stop - start)
        reason = first_illegal(new, self.graph)
        if reason is not None:
            raise Refused(f"relabel refused: {reason}")
        self.labels = new

    # ---------------------------------------------------------------- the episode
    def stop(self) -> None:
        if self.state is not RecState.RECORDING:
            raise Refused("stop refused: not recording")
        if self.labels:
            self.state = RecState.STOPPED
        else:
            self.clear()  # nothing was recorded: nothing to save

    def finish(self, end_board: np.ndarray, info: dict) -> None:
        """The end of a stopped episode: board image and env info after its last action."""
        self.end_board, self.end_info = end_board, dict(info)

    def episode(self) -> Episode:
        labels = np.asarray(self.labels, dtype=np.int64)
        info = self.end_info
        legal = first_illegal(labels, self.graph) is None
        meta = {
            "seed": self.seed,
            "friction": info["friction"],
            "scene": info["scene"],
            "benchmark": BENCHMARK,
            "source": "teleop",
            "success": bool(
                legal
                and self.graph.is_terminal(int(labels[-1]))
                and info["tool_returned"]
                and not info["diverged"]
            ),
            "wipe_completion": wipe_completion(self.start_board, self.end_board),  # paper metric
            "dirt_remaining": info["dirt_remaining"],
            "rework_count": rework_count(labels),
            "n_ticks": len(labels),
            "diverged": bool(info["diverged"]),
            "oracle_agreement": float(np.mean(labels == np.asarray(self.oracle))),
        }
        return Episode(
            images={n: np.stack(v) for n, v in self.images.items()},
            state=np.stack(self.states),
            action=np.stack(self.actions),
            phase=labels,
            meta=meta,
        )


@dataclass(frozen=True)
class TeleopStatus:
    """A consistent snapshot of the loop for the GUI and the API."""

    recording: RecState
    tick: int
    frames: int
    label: int | None  # the current label while recording
    oracle: int | None  # the privileged oracle's live phase (the suggestion)
    suggestion_legal: bool  # the oracle's phase differs from the label and is a legal next label
    seed: int | None  # of the recording, or of the episode waiting to be saved
    condition: str | None
    phase_sequence: list[int]  # run-length-collapsed labels recorded so far
    clamps: dict[str, bool]
    gripper: float
    locked: bool
    target: np.ndarray  # (7,) pos + wxyz, what the attractor heads for (inside the workspace)
    attractor: np.ndarray  # (7,) pos + wxyz, the attractor the env applied


class TeleopLoop:
    """The operator's control loop; the dashboard's session drives it like any ``Loop``."""

    variant = TELEOP
    judged = False  # the operator ends a demonstration; the session's trial judge does not

    def __init__(
        self, env: WipeEnv, config: TeleopConfig | None = None, graph: TaskGraph = WIPING_GRAPH
    ) -> None:
        self.env = env
        self.config = c = config or TeleopConfig()
        self.graph = graph
        ec = env.config
        self._lo = np.array(c.workspace_lo or ec.workspace_lo, dtype=float)
        self._hi = np.array(c.workspace_hi or ec.workspace_hi, dtype=float)
        self._dt = 1.0 / ec.tick_hz
        self.recorder = EpisodeRecorder(graph, max_frames=round(c.max_seconds * ec.tick_hz))
        self._lock = threading.RLock()
        self._ended = threading.Event()  # set when a stopped episode has its end board
        self._ended.set()
        self._end_due = False
        self._sim_thread: int | None = None
        self.done, self.done_reason = True, None
        self.episode, self.t = -1, 0
        self._transitions = 0  # label changes in this episode's recording (the TickRecord's q_t)
        self._obs: dict = {}
        self._info: dict = {}
        self._target_pos, self._target_R = np.zeros(3), R_REF.copy()
        self._cmd_pos, self._cmd_R = np.zeros(3), R_REF.copy()
        self._gripper, self._locked = 0.0, True
        self._clamps = {"workspace": False, "speed": False, "turn": False, "torque": False}
        self._events: list[str] = []

    # ---------------------------------------------------------------- Loop protocol (sim thread)
    def reset(self, seed: int | None = None, friction: str = "nominal", scene: str = "fixed") -> dict:
        """A fresh episode; an armed recorder starts recording it, a running recording is stopped first."""
        with self._lock:
            if self.recorder.state is RecState.RECORDING:
                self._stop()
            self._finish_end()
        obs, info = self.env.reset(seed=seed, options={"friction": friction, "scene": scene})
        with self._lock:
            self._sim_thread = threading.get_ident()
            self._obs, self._info = obs, info
            pose = info["attractor_pose"]
            self._cmd_pos, self._cmd_R = pose[:3].copy(), SO3(pose[3:]).as_matrix()
            self._target_pos = self._cmd_pos.copy()
            self._target_R = pad_down(self._cmd_R) if self._locked else self._cmd_R.copy()
            self._gripper = 0.0
            self._clamps = dict.fromkeys(self._clamps, False)
            self.episode, self.t, self._transitions = self.episode + 1, 0, 0
            self.done, self.done_reason = False, None
            if self.recorder.state is RecState.ARMED:
                self.recorder.start(seed, friction, self.env.render_board())
                self._events.append(f"record start seed={seed} friction={friction} scene={scene}")
        return obs

    def tick(self) -> TickRecord:
        if self.done:
            raise RuntimeError("episode is over; call reset()")
        rec = TickRecord(tick=self.t, time_s=self.t * self._dt, episode=self.episode, variant=TELEOP)
        with self._lock:
            self._finish_end()  # a stop since the last tick: the end is the state after the last action
            action, clamps = self._command()
            r = self.recorder
            full = False
            if r.state is RecState.RECORDING:
                full = r.add(self._obs, action, self._info["oracle_phase"])
                rec.accepted_phase = r.labels[-1]
                if len(r.labels) > 1 and r.labels[-2] != r.labels[-1]:
                    rec.transition = True
                    rec.rework = self.graph.is_rework(r.labels[-2], r.labels[-1])
                    self._transitions += 1
                rec.transition_seq = self._transitions
            rec.events, self._events = self._events, []
        rec.images = self._obs["pixels"]
        rec.ee_pose = np.asarray(self._info["ee_pose"])
        rec.command = action
        obs, _, _, _, info = self.env.step(action)  # truncation does not end teleop: the operator does
        env_clamps = info["clamps"]
        clamps["workspace"] |= env_clamps["workspace"]
        clamps["speed"] |= env_clamps["step_pos"]
        clamps["turn"] |= env_clamps["step_rot"]
        clamps["torque"] = env_clamps["torque"]
        rec.clamps = clamps
        rec.events.extend(f"clamp {k}" for k, on in clamps.items() if on)
        rec.attractor_pose = np.asarray(info["attractor_pose"])
        rec.oracle_phase = info["oracle_phase"]
        rec.dirt_remaining = info["dirt_remaining"]
        rec.contact_force = info["contact_force"]
        rec.grasped = info["grasped"]
        with self._lock:
            self._obs, self._info, self._clamps = obs, info, clamps
            att = rec.attractor_pose
            self._cmd_pos, self._cmd_R = att[:3].copy(), SO3(att[3:]).as_matrix()
            self.t += 1
            if info["diverged"]:
                self.done, self.done_reason = True, "diverged"
                rec.events.append("diverged: simulation became unstable")
            if self.recorder.state is RecState.RECORDING and (full or self.done):
                rec.events.append("record stop: " + ("diverged" if self.done else "maximum length reached"))
                self._stop()
            self._finish_end()
        return rec

    def _command(self) -> tuple[np.ndarray, dict[str, bool]]:
        """This tick's attractor: the target, boxed, reached at no more than v_max and ω_max."""
        target = np.clip(self._target_pos, self._lo, self._hi)
        step = target - self._cmd_pos
        n, v = float(np.linalg.norm(step)), self.config.max_speed * self._dt
        clamps = {"workspace": bool(np.any(target != self._target_pos)), "speed": n > v}
        if clamps["speed"]:
            step *= v / n
        rel = (SO3.from_matrix(self._cmd_R).inverse() @ SO3.from_matrix(self._target_R)).log()
        ang, w = float(np.linalg.norm(rel)), self.config.max_turn * self._dt
        clamps["turn"] = ang > w
        if clamps["turn"]:
            rel *= w / ang
        pos, R = self._cmd_pos + step, self._cmd_R @ SO3.exp(rel).as_matrix()
        return np.r_[pos, rotvec_from_matrix(R), self._gripper], clamps

    # ---------------------------------------------------------------- motion (any thread)
    def set_target(self, position: np.ndarray, wxyz: np.ndarray | None = None) -> None:
        """The gizmo's pose; outside the workspace the attractor stops at the box (a workspace clamp)."""
        with self._lock:
            self._target_pos = np.asarray(position, dtype=float).copy()
            if wxyz is not None:
                R = SO3(np.asarray(wxyz, dtype=float)).as_matrix()
                self._target_R = pad_down(R) if self._locked else R

    def nudge(self, delta: np.ndarray) -> None:
        """Move the target by ``delta`` [m] from where the attractor can go (hold buttons, hotkeys)."""
        with self._lock:
            self._target_pos = np.clip(self._target_pos, self._lo, self._hi) + np.asarray(delta, dtype=float)

    def set_gripper(self, closed: bool) -> None:
        with self._lock:
            self._gripper = 1.0 if closed else 0.0

    def set_locked(self, locked: bool) -> None:
        """Lock the orientation to pad-down (the heading stays free), or free it."""
        with self._lock:
            self._locked = bool(locked)
            if self._locked:
                self._target_R = pad_down(self._target_R)

    # ---------------------------------------------------------------- recording (any thread)
    def arm(self) -> None:
        """Record the next episode: the next reset starts the recording."""
        with self._lock:
            s = self.recorder.state
            if s is RecState.RECORDING:
                raise Refused("record refused: already recording; stop first")
            if s in (RecState.STOPPED, RecState.SAVING):
                raise Refused("record refused: save, discard or re-record the recorded episode first")
            self.recorder.state = RecState.ARMED

    def disarm(self) -> None:
        with self._lock:
            if self.recorder.state is RecState.ARMED:
                self.recorder.state = RecState.IDLE

    def stop(self) -> None:
        """End the recording at the last recorded frame; the episode then waits for save or discard."""
        with self._lock:
            self._stop()
            if threading.get_ident() == self._sim_thread:
                self._finish_end()

    def interrupt(self) -> None:
        """Sim thread, when the session stops ticking this loop: end a recording now, free the renderer."""
        with self._lock:
            if self.recorder.state is RecState.RECORDING:
                self._stop()
            self._finish_end()
        self.env.close()

    def next_phase(self) -> int:
        with self._lock:
            prev = self.recorder.label
            nxt = self.recorder.next_phase()
            self._events.append(f"label {self.graph.names[prev]} -> {self.graph.names[nxt]} (next phase)")
            return nxt

    def rewipe(self) -> int:
        with self._lock:
            prev = self.recorder.label
            nxt = self.recorder.rewipe()
            self._events.append(f"label {self.graph.names[prev]} -> {self.graph.names[nxt]} (re-wipe)")
            return nxt

    def set_label(self, phase: int) -> None:
        with self._lock:
            prev = self.recorder.set_label(phase)
            if prev != phase:
                self._events.append(f"label {self.graph.names[prev]} -> {self.graph.names[phase]}")

    def relabel(self, start: int, stop: int, phase: int) -> None:
        with self._lock:
            self.recorder.relabel(start, stop, phase)

    def timeline(self) -> tuple[np.ndarray, np.ndarray]:
        """(labels, oracle phases) of the frames recorded so far."""
        with self._lock:
            r = self.recorder
            return np.asarray(r.labels, dtype=np.int64), np.asarray(r.oracle, dtype=np.int64)

    def discard(self) -> None:
        """Drop the recording (running or stopped) or the armed request."""
        with self._lock:
            s = self.recorder.state
            if s is RecState.SAVING:
                raise Refused("discard refused: the episode is being saved")
            if s is RecState.IDLE:
                raise Refused("discard refused: nothing recorded")
            self.recorder.clear()
            self._end_due = False
            self._ended.set()

    def rerecord(self) -> tuple[int | None, str]:
        """Discard the episode and arm a new one; returns the (seed, friction) to reset with."""
        with self._lock:
            r = self.recorder
            if r.state not in (RecState.RECORDING, RecState.STOPPED):
                raise Refused("re-record refused: no episode to record again")
            seed, condition = r.seed, r.condition or "nominal"
            self.discard()
            r.state = RecState.ARMED
            return seed, condition

    def save(self, root: str | Path) -> int:
        """Append the stopped episode to the LeRobot dataset at ``root`` (atomic); its episode_index."""
        with self._lock:
            if self.recorder.state is not RecState.STOPPED:
                raise Refused(f"save refused: {self.recorder.state}; record an episode and stop it first")
        if not self._ended.wait(self.config.end_timeout):
            raise Refused(
                "save refused: the episode's end is not rendered yet (the teleop loop is not ticking)"
            )
        with self._lock:
            if self.recorder.state is not RecState.STOPPED:
                raise Refused("save refused: the episode was discarded")
            episode = self.recorder.episode()
            self.recorder.state = RecState.SAVING
        try:
            index = LeRobotWriter(root).append(episode)
        except BaseException:
            with self._lock:
                self.recorder.state = RecState.STOPPED
            raise
        with self._lock:
            self.recorder.clear()
        return index

    @property
    def info(self) -> dict:
        """The env's info after the last step (as ``ControlLoop.info``): what a ``TrialJudge`` reads."""
        with self._lock:
            return self._info

    @property
    def target(self) -> np.ndarray:
        """(7,) position + wxyz that the attractor heads for (the position boxed into the workspace)."""
        with self._lock:
            return np.r_[np.clip(self._target_pos, self._lo, self._hi), SO3.from_matrix(self._target_R).wxyz]

    def status(self) -> TeleopStatus:
        with self._lock:
            r = self.recorder
            recording = r.state is RecState.RECORDING
            oracle = self._info.get("oracle_phase")
            suggest = (
                recording
                and oracle is not None
                and oracle != r.label
                and first_illegal([*r.labels, oracle], self.graph) is None
            )
            return TeleopStatus(
                recording=r.state,
                tick=self.t,
                frames=len(r.labels),
                label=r.label if recording else None,
                oracle=oracle,
                suggestion_legal=bool(suggest),
                seed=r.seed,
                condition=r.condition,
                phase_sequence=phase_runs(np.asarray(r.labels, dtype=np.int64)),
                clamps=dict(self._clamps),
                gripper=self._gripper,
                locked=self._locked,
                target=self.target,
                attractor=np.asarray(self._info.get("attractor_pose", np.r_[self._cmd_pos, 1.0, 0, 0, 0])),
            )

    # ---------------------------------------------------------------- internals (lock held)
    def _stop(self) -> None:
        self.recorder.stop()
        if self.recorder.state is RecState.STOPPED:
            self._end_due = True
            self._ended.clear()
            self._events.append(f"record stop ({len(self.recorder.labels)} frames)")

    def _finish_end(self) -> None:
        """Sim thread: render the board at the end of a stopped episode (needs this thread's GL context)."""
        if self._end_due:
            self._end_due = False
            if self.recorder.state is RecState.STOPPED:
                self.recorder.finish(self.env.render_board(), self._info)
            self._ended.set()
