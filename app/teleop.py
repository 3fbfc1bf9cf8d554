"""Teleop mode of the dashboard: the request layer over the teleop loop.

:class:`Teleop` turns requests into calls on the :class:`~tract_core.teleop.TeleopLoop` and the
session: the viser panel (:mod:`app.teleop_panel`) passes the viser client id, the JSON API
(:mod:`app.teleop_api`) passes None. One viser client owns teleop at a time (it claims it with
"Take control" or by its first command, and loses it on "Release" or when it disconnects); requests
from other clients, and API requests while a client owns it, are refused with the owner's id. The
loop runs under the session as the run variant ``"teleop"`` in real-time pacing, so scene, plots and
the ``.rrd`` recording work as for a policy run; sim time advances only while the operator runs it,
at the session's rate (0.25-1x), so a demonstration is bounded by its sim length, not by wall time.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.paths import inside
from app.session import Loop, LoopFactory, RunConfig, Session, Speed, State, Status
from app.teleop_input import ray_plane
from tract_core.data.lerobot import LeRobotDataset, LeRobotWriter, is_dataset
from tract_core.errors import UsageError
from tract_core.sim.env import EnvConfig, WipeEnv
from tract_core.task_graph import WIPING_GRAPH
from tract_core.teleop import TELEOP, RecState, Refused, TeleopConfig, TeleopLoop

DATASET_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}(/[A-Za-z0-9][A-Za-z0-9._-]{0,63}){0,3}$"
_DATASET = re.compile(DATASET_PATTERN)
NAMES = WIPING_GRAPH.names


@dataclass(frozen=True)
class TeleopAppConfig:
    datasets: Path = Path("data")  # dataset names are folders under this root, nothing else is writable
    dataset: str = "teleop"  # the default dataset name
    env: EnvConfig = field(default_factory=EnvConfig)
    loop: TeleopConfig = field(default_factory=TeleopConfig)
    step_sizes: tuple[float, ...] = (0.001, 0.002, 0.005, 0.01, 0.02)  # [m] per hold repeat / key press
    default_step: float = 0.005
    rates: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)  # [sim s per wall s] the speed choices
    hold_hz: float = 10.0  # hold-button repeat rate: 5 mm steps move the target 5 cm/s
    panel_hz: float = 4.0  # status and timeline refresh rate
    idle_timeout: float = 300.0  # [sim s] a teleop run nobody drives (and that records no demo) ends then
    gizmo_scale: float = 0.15


@dataclass(frozen=True)
class EpisodeRow:
    index: int
    source: str
    length: int
    phase_sequence: list[int]
    success: bool | None
    rework_count: int
    seed: int | None
    wipe_completion: float | None


class Teleop:
    """Teleop requests on one session; ``client`` is the viser client id, or None for the API."""

    def __init__(self, config: TeleopAppConfig | None = None) -> None:
        self.config = config or TeleopAppConfig()
        self.session: Session | None = None
        self.owner: int | None = None
        self._loop: TeleopLoop | None = None
        self._lock = threading.Lock()
        self._idle_ticks = 0  # ticks since the last request that passed claim()

    # ---------------------------------------------------------------- wiring
    def factory(self, fallback: LoopFactory) -> LoopFactory:
        """The session's loop factory: the teleop loop for variant "teleop", ``fallback`` otherwise."""

        def make(run: RunConfig) -> Loop:
            return self.loop if run.variant == TELEOP else fallback(run)

        return make

    @property
    def loop(self) -> TeleopLoop:
        """The one teleop loop (built on first use; its env renders only in the sim thread)."""
        with self._lock:
            if self._loop is None:
                self._loop = TeleopLoop(WipeEnv(self.config.env), self.config.loop)
            return self._loop

    @property
    def built(self) -> TeleopLoop | None:
        """The teleop loop if it was ever used (display code must not build an env for nothing)."""
        return self._loop

    @property
    def active(self) -> bool:
        """Whether the session is running (or pausing) the teleop loop."""
        st = self.session.status if self.session is not None else None
        return st is not None and st.run.variant == TELEOP and st.state in (State.RUNNING, State.PAUSED)

    # ---------------------------------------------------------------- ownership
    def claim(self, client: int | None) -> None:
        """Check that ``client`` may drive teleop; a viser client claims it when nobody owns it."""
        with self._lock:
            if client is None:
                if self.owner is not None:
                    raise Refused(f"teleop is driven by viser client {self.owner}; it must release it first")
            elif self.owner is None:
                self.owner = client
            elif self.owner != client:
                raise Refused(
                    f"viser client {self.owner} drives teleop (you are client {client}); watch only"
                )
            self._idle_ticks = 0

    def end_if_idle(self, loop: Loop) -> None:
        """Sim thread, after each teleop tick: end the run once nobody has driven it for
        ``idle_timeout`` seconds of sim time, so that its tick count and .rrd stop growing. Sim time,
        not wall time: a paused run is not idle, whatever the clock says. A demo being recorded is
        bounded by its own maximum length instead."""
        with self._lock:
            self._idle_ticks += 1
            idle = self._idle_ticks / self.config.env.tick_hz
        if idle > self.config.idle_timeout and self.loop.recorder.state is not RecState.RECORDING:
            loop.done, loop.done_reason = True, f"teleop idle for {idle:.0f} s of sim time (nobody drove it)"

    def release(self, client: int) -> None:
        with self._lock:
            if self.owner == client:
                self.owner = None

    # ---------------------------------------------------------------- episode requests
    def enter(self, seed: int, friction: str, client: int | None) -> Status:
        """Teleop mode without recording: a fresh episode, paced in real time at the session's rate."""
        self.claim(client)
        return self._start(seed, friction)

    def record(self, seed: int, friction: str, client: int | None) -> Status:
        """Reset to a fresh episode and record it (LeRobot's record)."""
        self.claim(client)
        self.loop.arm()
        try:
            return self._start(seed, friction)
        except BaseException:
            self.loop.disarm()
            raise

    def stop(self, client: int | None) -> None:
        self.claim(client)
        self.loop.stop()
        if self.active and self.session.status.state is State.PAUSED:
            self.session.step(1)  # the end of the episode is rendered by the sim thread's next tick

    def save(self, dataset: str, client: int | None) -> tuple[Path, int]:
        """Append the stopped episode to ``dataset`` (LeRobot's save); returns (root, episode_index)."""
        self.claim(client)
        root = self.dataset_path(dataset)
        return root, self.loop.save(root)

    def discard(self, client: int | None) -> None:
        self.claim(client)
        self.loop.discard()

    def rerecord(self, client: int | None) -> Status:
        """Drop the episode and record it again from the same seed (LeRobot's re-record)."""
        self.claim(client)
        seed, friction = self.loop.rerecord()
        try:
            return self._start(seed or 0, friction)
        except BaseException:
            self.loop.disarm()
            raise

    def label(self, event: str | int, client: int | None) -> int:
        """A label change checked against the task graph; returns the new label.

        ``event``: "next" (n(c)), "rewipe" (P4 -> P2), "oracle" (the oracle's live phase) or a phase.
        """
        self.claim(client)
        loop = self.loop
        if isinstance(event, int):
            loop.set_label(event)
            return event
        if event == "next":
            return loop.next_phase()
        if event == "rewipe":
            return loop.rewipe()
        if event == "oracle":
            oracle = loop.status().oracle
            if oracle is None:
                raise Refused("no oracle suggestion yet")
            loop.set_label(oracle)
            return oracle
        raise Refused(f"unknown label event {event!r} (next, rewipe, oracle)")

    def relabel(self, start: int, stop: int, phase: int, client: int | None) -> None:
        self.claim(client)
        self.loop.relabel(start, stop, phase)

    # ---------------------------------------------------------------- sim time requests
    def run(self, running: bool | None, client: int | None) -> Status:
        """Run (True) or pause (False) the teleop episode's sim time; None flips it. Paused, the loop
        does not tick, so a recording adds no frame."""
        self._driving(client)
        session = self._attached()
        if running is None:
            running = session.status.state is State.PAUSED
        return session.resume() if running else session.pause()

    def set_rate(self, rate: float, client: int | None) -> Status:
        """Sim seconds per wall second of real-time pacing (``Session.set_rate``: 0.25-1)."""
        self.claim(client)
        return self._attached().set_rate(rate)

    # ---------------------------------------------------------------- motion requests
    def move_to(self, position: np.ndarray, wxyz: np.ndarray, client: int | None) -> None:
        self._driving(client).set_target(position, wxyz)

    def nudge(self, delta: np.ndarray, client: int | None) -> None:
        self._driving(client).nudge(delta)

    def point(self, origin: Sequence[float], direction: Sequence[float], client: int | None) -> np.ndarray:
        """A click in the 3-D view: the target goes where the click ray meets the horizontal plane at
        the target's height (:func:`~app.teleop_input.ray_plane`), orientation kept, snapped into the
        workspace; returns the new target position."""
        loop = self._driving(client)
        z = float(loop.target[2])
        hit = ray_plane(origin, direction, z)
        if hit is None:
            raise Refused(
                f"the click ray does not meet the target's plane z = {z:.3f} m (it points up or along "
                "it): click below the horizon"
            )
        loop.set_target(hit)
        return self.snap(loop)

    @staticmethod
    def snap(loop: TeleopLoop) -> np.ndarray:
        """Move the target into the workspace box (where the attractor stops anyway); its position."""
        target = loop.target
        loop.set_target(target[:3], target[3:])
        return target[:3]

    def gripper(self, closed: bool | None, client: int | None) -> None:
        """Close (True) or open (False) the gripper; None flips it."""
        loop = self._driving(client)
        loop.set_gripper(loop.status().gripper < 0.5 if closed is None else closed)

    def lock(self, locked: bool, client: int | None) -> None:
        self._driving(client).set_locked(locked)

    # ---------------------------------------------------------------- datasets
    def dataset_path(self, name: str) -> Path:
        """``name`` under the datasets root; anything that would leave the root is refused."""
        path = inside(self.config.datasets, name) if _DATASET.match(name) else None
        if path is None:
            raise UsageError(f"dataset must be a relative path under {self.config.datasets}/, got {name!r}")
        return path

    def episodes(self, dataset: str) -> list[EpisodeRow] | None:
        """The dataset's episodes, or None when there is no dataset there yet."""
        root = self.dataset_path(dataset)
        if not is_dataset(root):
            return None
        rows = LeRobotDataset(root).episodes.to_dicts()
        return [
            EpisodeRow(
                index=r["episode_index"],
                source=r["source"],
                length=r["length"],
                phase_sequence=list(r["phase_sequence"]),
                success=r["success"],
                rework_count=r["rework_count"],
                seed=r["seed"],
                wipe_completion=r["wipe_completion"],
            )
            for r in rows
        ]

    def delete(self, dataset: str, index: int, client: int | None) -> None:
        """Remove one episode; the writer rewrites the dataset with indices renumbered."""
        self.claim(client)
        rows = self.episodes(dataset)
        if rows is None or not 0 <= index < len(rows):
            raise LookupError(f"dataset {dataset!r} has no episode {index}")
        LeRobotWriter(self.dataset_path(dataset)).delete(index)

    # ---------------------------------------------------------------- internals
    def _driving(self, client: int | None) -> TeleopLoop:
        self.claim(client)
        if not self.active:
            raise Refused("teleop mode is off: press 'Teleop mode' or 'Record' first")
        return self.loop

    def _attached(self) -> Session:
        if self.session is None:
            raise RuntimeError("teleop_panel.attach() was not called")
        return self.session

    def _start(self, seed: int, friction: str) -> Status:
        """A teleop episode in the session's current scene, paced in real time (at the session's rate)."""
        session = self._attached()
        session.set_speed(Speed.REALTIME)
        scene = session.status.run.scene
        return session.start(RunConfig(variant=TELEOP, seed=int(seed), friction=friction, scene=scene))
