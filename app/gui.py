"""viser GUI controls that mirror the JSON API: the same Session calls, the same validation."""

from __future__ import annotations

from collections.abc import Callable

import viser

from app.loops import FRICTIONS, VARIANTS, Catalog
from app.session import Loop, RunConfig, Session, Speed, Status
from app.throttle import Throttle
from tract_core.telemetry import TickRecord
from tract_core.world import SCENES

DEFAULT_CHECKPOINT = "(variant default)"


class ControlPanel:
    """Run settings, start / pause / resume / step / reset, speed and a status line, in the current
    GUI container."""

    def __init__(self, server: viser.ViserServer, session: Session, catalog: Catalog) -> None:
        self.session = session
        self.catalog = catalog
        self._status_due = Throttle(2.0)
        gui = server.gui
        run = session.status.run
        self.status = gui.add_markdown("**idle**")
        self.variant = gui.add_dropdown("variant", VARIANTS, initial_value=run.variant)
        self.checkpoint = gui.add_dropdown(
            "checkpoint", self._checkpoint_options(), initial_value=run.checkpoint or DEFAULT_CHECKPOINT
        )
        self.seed = gui.add_number("seed", run.seed, min=0, max=2**31 - 1, step=1)
        self.friction = gui.add_dropdown("friction", FRICTIONS, initial_value=run.friction)
        self.scene = gui.add_dropdown("scene", SCENES, initial_value=run.scene)
        speeds = tuple(s.value for s in Speed)
        self.speed = gui.add_dropdown("speed", speeds, initial_value=session.status.speed)
        self.start = gui.add_button("Start run")
        self.controls = gui.add_button_group("", ("Pause", "Resume", "Step", "Reset"))
        self.start.on_click(lambda _: self._do(lambda: session.start(self._run_config())))
        self.controls.on_click(lambda event: self._control(event.target.value))
        self.speed.on_update(lambda _: self._do(lambda: session.set_speed(Speed(self.speed.value))))

    def _checkpoint_options(self) -> tuple[str, ...]:
        return (DEFAULT_CHECKPOINT, *sorted(self.catalog.checkpoints()))

    def _run_config(self) -> RunConfig:
        ckpt = self.checkpoint.value
        return RunConfig(
            variant=self.variant.value,
            checkpoint=None if ckpt == DEFAULT_CHECKPOINT else ckpt,
            seed=int(self.seed.value),
            friction=self.friction.value,
            scene=self.scene.value,
        )

    def _control(self, which: str) -> None:
        s = self.session
        actions: dict[str, Callable[[], Status]] = {
            "Pause": s.pause,
            "Resume": s.resume,
            "Step": s.step,
            "Reset": lambda: s.reset(self._run_config()),
        }
        self._do(actions[which])

    def _do(self, request: Callable[[], Status]) -> None:
        try:
            self.show(request())
        except Exception as exc:  # shown to the user; the server keeps going
            self.status.content = f"**refused:** {exc}"

    def show(self, st: Status) -> None:
        lines = [
            f"**{st.state}** · {st.run.variant} · seed {st.run.seed} · {st.run.friction} · "
            f"{st.run.scene} scene · {st.speed}",
            f"tick {max(st.tick, 0)} · t = {st.sim_time:.1f} s · {st.tick_rate:.0f} ticks/s",
        ]
        if st.recording:
            lines.append(f"recording `{st.recording}`")
        if st.verdict is not None:
            lines.append(f"**verdict:** {st.verdict.summary()}")
        elif st.reason:
            lines.append(f"reason: {st.reason}")
        self.status.content = "  \n".join(lines)

    # Listener: keep the status line current (2 Hz during a run)
    def begin(self, loop: Loop, run: RunConfig) -> None:
        self.checkpoint.options = self._checkpoint_options()

    def tick(self, loop: Loop, rec: TickRecord) -> None:
        if self._status_due.due():
            self.show(self.session.status)

    def end(self, loop: Loop | None, status: Status) -> None:
        self.show(status)
