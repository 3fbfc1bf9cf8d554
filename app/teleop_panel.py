"""The viser side of teleop: the Teleop folder, the gizmo, the clamp marker and the scene click.

:class:`TeleopPanel` holds a transform gizmo at the target, a sphere at the attractor that turns red
while a clamp acts, click-to-go in the 3-D view (while teleop is on), hold-to-move buttons with a
step-size choice, run / pause and the speed (sim seconds per wall second), the hotkeys of
:data:`~app.teleop_input.SHORTCUTS` (viser commands, listed in the folder), gripper and orientation
lock, record / stop / save / discard / re-record, the phase-label buttons with the oracle's
suggestion, a label timeline for corrections, and the dataset's episodes. Every control calls the
:class:`~app.teleop.Teleop` request layer with the tab's client id.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import viser
from viser import uplot

from app.loops import FRICTIONS
from app.session import Loop, RunConfig, Session, Status
from app.teleop import NAMES, Teleop
from app.teleop_input import MOVES, SHORTCUTS, move_delta, shortcuts_markdown
from app.teleop_text import episodes_markdown, rate_label, status_markdown
from app.throttle import Throttle
from tract_core.errors import UsageError
from tract_core.telemetry import TickRecord
from tract_core.teleop import TELEOP, RecState, Refused

GREEN, RED = (40, 200, 80), (230, 30, 30)
POINTER_HELP = (
    "**click** in the 3-D view: the target goes there on its current height (U / M change it; "
    "viser sends no scroll or drag of the view); the gizmo sets the exact pose"
)


def attach(teleop: Teleop, server: viser.ViserServer, session: Session) -> TeleopPanel:
    """Bind ``teleop`` to ``session``, build its viser panel and register it as a session listener."""
    teleop.session = session
    panel = TeleopPanel(server, teleop, session)
    session.add_listener(panel)
    server.on_client_disconnect(lambda client: teleop.release(client.client_id))
    return panel


class TeleopPanel:
    """The Teleop folder of the viser GUI, the gizmo and the clamp marker; a session listener."""

    def __init__(self, server: viser.ViserServer, teleop: Teleop, session: Session) -> None:
        self.server, self.teleop, self.session = server, teleop, session
        c = teleop.config
        gui = server.gui
        self._panel_due = Throttle(c.panel_hz)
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
            self.sim = gui.add_button_group("sim", ("Run", "Pause"))
            self.rates = {rate_label(r): r for r in c.rates}
            self.rate = gui.add_dropdown(
                "speed",
                tuple(self.rates),
                initial_value=rate_label(c.rates[-1]),
                hint="sim seconds per wall second",
            )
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
                    for name, key in MOVES.items()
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
            with gui.add_folder("Keys and pointer"):
                gui.add_markdown(f"{shortcuts_markdown()}\n\n{POINTER_HELP}")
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
        self.sim.on_click(lambda e: self._do(e, lambda cid: t.run(e.target.value == "Run", cid)))
        self.rate.on_update(lambda e: self._do(e, lambda cid: t.set_rate(self.rates[self.rate.value], cid)))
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
            button.on_hold(lambda e, name=name: self._do(e, self._mover(name)), callback_hz=t.config.hold_hz)
        actions: dict[str, Callable[[int | None], Any]] = {
            **{name: self._mover(name) for name in MOVES},
            "gripper": lambda cid: t.gripper(None, cid),
            "run": lambda cid: t.run(None, cid),
            **{name: lambda cid, name=name: t.label(name, cid) for name in ("next", "rewipe", "oracle")},
            "record": episode["Record"],
            "stop": episode["Stop"],
            "save": episode["Save"],
            "discard": episode["Discard"],
        }
        self.commands = {  # hotkey -> the viser command it triggers
            s.key: gui.add_command(f"teleop: {s.label}", hotkey=s.key) for s in SHORTCUTS
        }
        for s in SHORTCUTS:
            self.commands[s.key].on_trigger(lambda e, fn=actions[s.action]: self._do(e, fn))
        self.gizmo.on_update(self._on_gizmo)
        for handle in (self.seed, self.friction, self.step, self.dataset, self.range, self.phase, self.index):
            self._kept[handle.label] = handle.value
            handle.on_update(self._guard)

    def _do(self, event: Any, fn: Callable[[int | None], Any]) -> None:
        """Run a request for the event's client; a refusal is shown to all and notified to that client."""
        if event.client_id is None:  # viser calls back on this server's own assignments: not a request
            return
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
        if event.client_id is None:  # this server's own assignment (an undo, a refresh)
            return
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
            t.snap(t.loop)
            self._snap_gizmo(force=True)

    def _on_click(self, event: viser.SceneClickEvent) -> None:
        self._do(event, lambda cid: self.teleop.point(event.ray_origin, event.ray_direction, cid))

    def _mover(self, axis: str) -> Callable[[int | None], None]:
        """The request of a move button or key: a nudge by the chosen step along ``axis`` ("+x".."-z")."""
        return lambda cid: self.teleop.nudge(move_delta(axis, self.steps[self.step.value]), cid)

    # ---------------------------------------------------------------- Listener (sim thread)
    def begin(self, loop: Loop, run: RunConfig) -> None:
        mine, teleop = run.variant == TELEOP, self.teleop.built
        if not mine and teleop is not None:
            teleop.interrupt()  # a policy run took over: end a recording, free the renderer
        self.gizmo.visible = self.marker.visible = mine
        self._pointer(mine)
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
        self._pointer(False)
        self.refresh(force=True)

    def _pointer(self, on: bool) -> None:
        """Scene clicks reach teleop only while it runs: a policy run's viewers click for nothing."""
        self.server.scene.remove_click_callback(self._on_click)
        if on:
            self.server.scene.on_click()(self._on_click)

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
        if not self._panel_due.due(force):
            return
        t, loop = self.teleop, self.teleop.built
        st = loop.status() if loop is not None else None
        sim = self.session.status
        text = status_markdown(st, t.active, t.owner, sim)
        if text != self.status.content:
            self.status.content = text
        shown = rate_label(sim.rate)  # undo a refused choice, show one made elsewhere (if offered)
        if shown != self.rate.value and shown in self.rates:
            self.rate.value = shown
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
        self.table.content = episodes_markdown(rows, self.dataset.value)


def _step_label(step: float) -> str:
    return f"{step * 1000:g} mm"
