"""Teleop mode of the dashboard: the request layer over the teleop loop, and its viser panel.

:class:`Teleop` turns requests into calls on the :class:`~tract_core.teleop.TeleopLoop` and the
session: the GUI passes the viser client id, the JSON API passes None. One viser client owns teleop
at a time (it claims it with "Take control" or by its first command, and loses it on "Release" or
when it disconnects); requests from other clients, and API requests while a client owns it, are
refused with the owner's id. The loop runs under the session as the run variant ``"teleop"`` at
real-time speed, so scene, plots and the ``.rrd`` recording work as for a policy run.

:class:`TeleopPanel` is the viser side: a transform gizmo at the target, a sphere at the attractor
that turns red while a clamp acts, hold-to-move buttons with a step-size choice, hotkeys (viser
commands), gripper and orientation lock, record / stop / save / discard / re-record, the phase-label
buttons with the oracle's suggestion, a label timeline for corrections, and the dataset's episodes.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import viser
from viser import uplot

from app.loops import FRICTIONS
from app.paths import inside
from app.session import Loop, LoopFactory, RunConfig, Session, Speed, State, Status
from tract_core.data.lerobot import LeRobotDataset, LeRobotWriter, is_dataset
from tract_core.errors import UsageError
from tract_core.sim.env import EnvConfig, WipeEnv
from tract_core.task_graph import PHASE_DESCRIPTIONS, WIPING_GRAPH
from tract_core.telemetry import TickRecord
from tract_core.teleop import TELEOP, RecState, Refused, TeleopConfig, TeleopLoop, TeleopStatus

DATASET_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}(/[A-Za-z0-9][A-Za-z0-9._-]{0,63}){0,3}$"
_DATASET = re.compile(DATASET_PATTERN)
NAMES = WIPING_GRAPH.names
AXES = {"x": 0, "y": 1, "z": 2}
# hotkeys (viser commands): I/K, J/L, U/M move the target along ±x, ±y, ±z by the chosen step
MOVE_KEYS = {"+x": "I", "-x": "K", "+y": "J", "-y": "L", "+z": "U", "-z": "M"}
GREEN, RED = (40, 200, 80), (230, 30, 30)


@dataclass(frozen=True)
class TeleopAppConfig:
    datasets: Path = Path("data")  # dataset names are folders under this root, nothing else is writable
    dataset: str = "teleop"  # the default dataset name
    env: EnvConfig = field(default_factory=EnvConfig)
    loop: TeleopConfig = field(default_factory=TeleopConfig)
    step_sizes: tuple[float, ...] = (0.001, 0.002, 0.005, 0.01, 0.02)  # [m] per hold repeat / key press
    default_step: float = 0.005
    hold_hz: float = 10.0  # hold-button repeat rate: 5 mm steps move the target 5 cm/s
    panel_hz: float = 4.0  # status and timeline refresh rate
    idle_timeout: float = 300.0  # [s] a teleop run nobody drives (and that records no demo) ends then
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
        self._last_input = time.monotonic()  # of the last request that passed claim()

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
            self._last_input = time.monotonic()

    def end_if_idle(self, loop: Loop) -> None:
        """Sim thread, after each teleop tick: end the run once nobody has driven it for
        ``idle_timeout`` seconds, so that its tick count and .rrd stop growing. A demo being recorded
        is bounded by its own maximum length instead."""
        idle = time.monotonic() - self._last_input
        if idle > self.config.idle_timeout and self.loop.recorder.state is not RecState.RECORDING:
            loop.done, loop.done_reason = True, f"teleop idle for {idle:.0f} s (nobody drove it)"

    def release(self, client: int) -> None:
        with self._lock:
            if self.owner == client:
                self.owner = None

    # ---------------------------------------------------------------- episode requests
    def enter(self, seed: int, friction: str, client: int | None) -> Status:
        """Teleop mode without recording: a fresh episode, at real-time speed."""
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

    # ---------------------------------------------------------------- motion requests
    def move_to(self, position: np.ndarray, wxyz: np.ndarray, client: int | None) -> None:
        self._driving(client).set_target(position, wxyz)

    def nudge(self, delta: np.ndarray, client: int | None) -> None:
        self._driving(client).nudge(delta)

    def gripper(self, closed: bool, client: int | None) -> None:
        self._driving(client).set_gripper(closed)

    def toggle_gripper(self, client: int | None) -> None:
        loop = self._driving(client)
        loop.set_gripper(loop.status().gripper < 0.5)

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

    def _start(self, seed: int, friction: str) -> Status:
        """A teleop episode in the session's current scene."""
        if self.session is None:
            raise RuntimeError("Teleop.attach() was not called")
        self.session.set_speed(Speed.REALTIME)
        scene = self.session.status.run.scene
        return self.session.start(RunConfig(variant=TELEOP, seed=int(seed), friction=friction, scene=scene))

    def attach(self, server: viser.ViserServer, session: Session) -> TeleopPanel:
        """Build the viser panel and register it as a session listener."""
        self.session = session
        panel = TeleopPanel(server, self)
        session.add_listener(panel)
        server.on_client_disconnect(lambda client: self.release(client.client_id))
        return panel


def describe(phase: int | None) -> str:
    return "–" if phase is None else f"{NAMES[phase]} ({PHASE_DESCRIPTIONS[phase]})"


def status_markdown(st: TeleopStatus | None, active: bool, owner: int | None) -> str:
    """The panel's status text (also what the browser test reads)."""
    who = "nobody (any tab can take control)" if owner is None else f"viser client {owner}"
    lines = [f"**teleop {'on' if active else 'off'}** · driven by {who}"]
    if st is None:
        return lines[0]
    if st.recording is RecState.RECORDING:
        lines.append(f"● **recording** · {st.frames} frames ({st.frames / 30:.1f} s) · seed {st.seed}")
        lines.append(f"label **{describe(st.label)}**")
        hint = " → *Take suggestion* would apply it" if st.suggestion_legal else ""
        lines.append(f"oracle suggests {describe(st.oracle)}{hint}")
    elif st.recording is RecState.STOPPED:
        phases = " ".join(NAMES[p] for p in st.phase_sequence)
        lines.append(f"**episode ready**: {st.frames} frames · {phases} · save, discard or re-record")
    else:
        lines.append(f"recorder {st.recording}")
    if active:
        on = [k for k, v in st.clamps.items() if v]
        gripper = "closed" if st.gripper > 0.5 else "open"
        lock = "locked pad-down" if st.locked else "free"
        lines.append(f"clamps: {', '.join(on) or 'none'} · gripper {gripper} · orientation {lock}")
    return "  \n".join(lines)


class TeleopPanel:
    """The Teleop folder of the viser GUI, the gizmo and the clamp marker; a session listener."""

    def __init__(self, server: viser.ViserServer, teleop: Teleop) -> None:
        self.server, self.teleop = server, teleop
        c = teleop.config
        gui = server.gui
        self._last_panel = 0.0
        self._dragging = False
        self._shown_target: np.ndarray | None = None
        self._red = False
        self._frames_shown = -1
        self._kept: dict[str, Any] = {}  # label -> the driving tab's value of each guarded input
        self.steps = {_step_label(s): s for s in c.step_sizes}
        with gui.add_folder("Teleop", order=0.5):
            self.status = gui.add_markdown("**teleop off**")
            self.message = gui.add_markdown("")
            self.seed = gui.add_number("seed", 0, min=0, max=2**31 - 1, step=1)
            self.friction = gui.add_dropdown("friction", FRICTIONS, initial_value=FRICTIONS[0])
            self.mode = gui.add_button("Teleop mode", hint="a fresh episode to drive, not recorded")
            self.control = gui.add_button_group("control", ("Take control", "Release"))
            with gui.add_folder("Motion"):
                self.gripper = gui.add_button_group("gripper", ("Open", "Close"))
                self.lock = gui.add_checkbox(
                    "lock pad-down", True, hint="keep the pad facing down (yaw free)"
                )
                self.step = gui.add_dropdown(
                    "step", tuple(self.steps), initial_value=_step_label(c.default_step)
                )
                self.hold = {
                    name: gui.add_button(name, hint=f"hold to move (key {key})")
                    for name, key in MOVE_KEYS.items()
                }
            with gui.add_folder("Record"):
                self.episode = gui.add_button_group(
                    "episode", ("Record", "Stop", "Save", "Discard", "Re-record")
                )
                self.labels = gui.add_button_group(
                    "label", ("Next phase", "Re-wipe (P4->P2)", "Take suggestion")
                )
                self.dataset = gui.add_text("dataset", c.dataset, hint=f"a folder under {c.datasets}/")
            with gui.add_folder("Timeline", expand_by_default=False):
                self.timeline = gui.add_uplot(
                    (np.zeros(1), np.full(1, np.nan), np.full(1, np.nan)),
                    (
                        uplot.Series(label="frame"),
                        uplot.Series(label="label", stroke="#1f6feb", width=2.5),
                        uplot.Series(label="oracle", stroke="#999999", width=1, dash=(4.0, 4.0)),
                    ),
                    title="labels of the recorded frames",
                    scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(range=(-0.3, 5.3))},
                    axes=(uplot.Axis(), uplot.Axis(splits=tuple(float(p) for p in range(6)), values=NAMES)),
                    height=150,
                )
                self.range = gui.add_multi_slider("frames", 0, 1, 1, (0, 1))
                self.phase = gui.add_dropdown("phase", NAMES, initial_value=NAMES[0])
                self.relabel = gui.add_button("Set label of range")
            with gui.add_folder("Episodes", expand_by_default=False):
                self.table = gui.add_markdown("")
                self.index = gui.add_number("episode", 0, min=0, step=1)
                self.delete = gui.add_button("Delete episode", color="red")
                self.refresh_list = gui.add_button("Refresh list")
        self.gizmo = server.scene.add_transform_controls(
            "/teleop/target", scale=c.gizmo_scale, depth_test=False, visible=False
        )
        self.marker = server.scene.add_icosphere(  # around the fingertips, so the hand does not hide it
            "/teleop/attractor", radius=0.02, color=GREEN, opacity=0.6, visible=False
        )
        self._wire(gui)
        self._show_episodes()

    # ---------------------------------------------------------------- callbacks
    def _wire(self, gui: viser.GuiApi) -> None:
        t = self.teleop
        self.mode.on_click(lambda e: self._do(e, lambda cid: t.enter(*self._run(), cid)))
        self.control.on_click(lambda e: self._do(e, lambda cid: self._control(e.target.value, cid)))
        self.gripper.on_click(lambda e: self._do(e, lambda cid: t.gripper(e.target.value == "Close", cid)))
        self.lock.on_update(lambda e: self._do(e, lambda cid: t.lock(self.lock.value, cid)))
        episode: dict[str, Callable[[int | None], Any]] = {
            "Record": lambda cid: t.record(*self._run(), cid),
            "Stop": t.stop,
            "Save": self._save,
            "Discard": t.discard,
            "Re-record": t.rerecord,
        }
        self.episode.on_click(lambda e: self._do(e, episode[e.target.value]))
        events = {"Next phase": "next", "Re-wipe (P4->P2)": "rewipe", "Take suggestion": "oracle"}
        self.labels.on_click(lambda e: self._do(e, lambda cid: t.label(events[e.target.value], cid)))
        self.relabel.on_click(lambda e: self._do(e, self._relabel))
        self.delete.on_click(lambda e: self._do(e, lambda cid: self._confirm_delete(e, cid)))
        self.refresh_list.on_click(lambda _: self._show_episodes())
        for name, button in self.hold.items():
            button.on_hold(
                lambda e, name=name: self._do(e, lambda cid: t.nudge(self._delta(name), cid)),
                callback_hz=t.config.hold_hz,
            )
        for name, key in MOVE_KEYS.items():
            cmd = gui.add_command(f"teleop: move {name}", hotkey=key)
            cmd.on_trigger(lambda e, name=name: self._do(e, lambda cid: t.nudge(self._delta(name), cid)))
        for label, key, fn in (
            ("teleop: next phase", "N", lambda cid: t.label("next", cid)),
            ("teleop: re-wipe (P4->P2)", "B", lambda cid: t.label("rewipe", cid)),
            ("teleop: toggle gripper", "G", t.toggle_gripper),
        ):
            gui.add_command(label, hotkey=key).on_trigger(lambda e, fn=fn: self._do(e, fn))
        self.gizmo.on_update(self._on_gizmo)
        for handle in (self.seed, self.friction, self.step, self.dataset, self.range, self.phase, self.index):
            self._kept[handle.label] = handle.value
            handle.on_update(self._guard)

    def _do(self, event: Any, fn: Callable[[int | None], Any]) -> None:
        """Run a request for the event's client; a refusal is shown to all and notified to that client."""
        if self.message.content:
            self.message.content = ""  # the last outcome; ``fn`` may write its own
        try:
            fn(event.client_id)
        except (ValueError, UsageError, LookupError, TimeoutError) as exc:  # Refused is a ValueError
            self._refuse(event, exc)
        self.refresh(force=True)

    def _refuse(self, event: Any, exc: Exception) -> None:
        self.message.content = f"**refused:** {exc}"
        if event.client is not None:
            event.client.add_notification("teleop refused", str(exc), color="red", auto_close_seconds=6.0)

    def _guard(self, event: Any) -> None:
        """An input only the driving tab may change: a watcher's edit is undone (it claims a free teleop)."""
        handle = event.target
        try:
            self.teleop.claim(event.client_id)
        except Refused as exc:
            handle.value = self._kept[handle.label]
            self._refuse(event, exc)
        else:
            self._kept[handle.label] = handle.value

    def _run(self) -> tuple[int, str]:
        return int(self.seed.value), self.friction.value

    def _control(self, which: str, client: int | None) -> None:
        if which == "Release":
            self.teleop.release(client)
        else:
            self.teleop.claim(client)

    def _save(self, client: int | None) -> None:
        root, index = self.teleop.save(self.dataset.value, client)
        self.message.content = f"saved episode {index} to `{root}`"
        self._show_episodes()

    def _relabel(self, client: int | None) -> None:
        start, stop = (int(v) for v in self.range.value)
        self.teleop.relabel(start, stop + 1, NAMES.index(self.phase.value), client)
        self._frames_shown = -1

    def _confirm_delete(self, event: Any, client: int | None) -> None:
        self.teleop.claim(client)
        index, dataset = int(self.index.value), self.dataset.value
        rows = self.teleop.episodes(dataset)
        if rows is None or not 0 <= index < len(rows):
            raise LookupError(f"dataset {dataset!r} has no episode {index}")
        row = rows[index]
        with event.client.gui.add_modal(f"Delete episode {index} of {dataset}?") as modal:
            event.client.gui.add_markdown(
                f"{row.source}, {row.length} frames, seed {row.seed}; this rewrites the dataset."
            )
            yes, no = (
                event.client.gui.add_button("Delete", color="red"),
                event.client.gui.add_button("Cancel"),
            )

        def confirm(e: Any) -> None:
            modal.close()
            self._do(e, lambda cid: self.teleop.delete(dataset, index, cid))
            self._show_episodes()

        yes.on_click(confirm)
        no.on_click(lambda _: modal.close())

    async def _on_gizmo(self, event: viser.TransformControlsEvent) -> None:
        """Owner's drags set the target (snapped into the workspace on release); others' are undone."""
        t = self.teleop
        try:
            t.move_to(event.target.position, event.target.wxyz, event.client_id)
        except Refused as exc:
            self._dragging = False
            self._snap_gizmo(force=True)
            self.message.content = f"**refused:** {exc}"
            return
        self._dragging = event.phase != "end"
        if event.phase == "end":
            target = t.loop.target
            t.loop.set_target(target[:3], target[3:])
            self._snap_gizmo(force=True)

    def _delta(self, name: str) -> np.ndarray:
        d = np.zeros(3)
        d[AXES[name[1]]] = (1.0 if name[0] == "+" else -1.0) * self.steps[self.step.value]
        return d

    # ---------------------------------------------------------------- Listener (sim thread)
    def begin(self, loop: Loop, run: RunConfig) -> None:
        mine, teleop = run.variant == TELEOP, self.teleop.built
        if not mine and teleop is not None:
            teleop.interrupt()  # a policy run took over: end a recording, free the renderer
        self.gizmo.visible = self.marker.visible = mine
        self._shown_target = None
        self.refresh(force=True)

    def tick(self, loop: Loop, rec: TickRecord) -> None:
        if rec.variant != TELEOP:
            return
        self.teleop.end_if_idle(loop)
        self.marker.position = rec.attractor_pose[:3]
        red = any(rec.clamps.values())
        if red != self._red:
            self._red = red
            self.marker.color = RED if red else GREEN
        self._snap_gizmo()
        self.refresh()

    def end(self, loop: Loop | None, status: Status) -> None:
        self.refresh(force=True)

    # ---------------------------------------------------------------- display
    def _snap_gizmo(self, force: bool = False) -> None:
        """Put the gizmo on the target when something other than a drag moved it (nudges, resets)."""
        loop = self.teleop.built
        if loop is None or (self._dragging and not force):
            return
        target = loop.target
        if force or self._shown_target is None or not np.allclose(target, self._shown_target):
            self._shown_target = target
            with self.server.atomic():
                self.gizmo.position, self.gizmo.wxyz = target[:3], target[3:]

    def refresh(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last_panel < 1.0 / self.teleop.config.panel_hz:
            return
        self._last_panel = now
        t, loop = self.teleop, self.teleop.built
        st = loop.status() if loop is not None else None
        text = status_markdown(st, t.active, t.owner)
        if text != self.status.content:
            self.status.content = text
        if st is None:
            return
        if self.lock.value != st.locked:  # undo a refused toggle
            self.lock.value = st.locked
        if st.recording is not RecState.RECORDING and st.frames != self._frames_shown:
            self._frames_shown = st.frames  # the timeline is for corrections: drawn once recording stops
            labels, oracle = loop.timeline()
            frames = np.arange(len(labels), dtype=float)
            self.timeline.data = (frames, labels.astype(float), oracle.astype(float))
            if st.recording is RecState.STOPPED and st.frames > 1:
                self.range.max = st.frames - 1
                self.range.value = self._kept[self.range.label] = (0, st.frames - 1)

    def _show_episodes(self) -> None:
        try:
            rows = self.teleop.episodes(self.dataset.value)
        except UsageError as exc:
            self.table.content = f"**{exc}**"
            return
        if rows is None:
            self.table.content = f"no dataset at `{self.dataset.value}` yet: *Save* creates it"
            return
        lines = ["| # | source | frames | phases | success |", "|---|---|---|---|---|"]
        for r in rows:
            phases = " ".join(str(p) for p in r.phase_sequence)
            lines.append(
                f"| {r.index} | {r.source} | {r.length} | {phases} | {'yes' if r.success else 'no'} |"
            )
        self.table.content = "\n".join(lines)


def _step_label(step: float) -> str:
    return f"{step * 1000:g} mm"
