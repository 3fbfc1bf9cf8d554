"""The session listener that keeps the viser view live: scene, policy cameras and plots.

Plots take every tick into their buffer and are sent at ``PlotConfig.hz``; the scene and camera
images are sent at ``scene_hz`` / ``camera_hz`` of wall-clock time, so running "as fast as
possible" does not flood the browsers. :class:`Costs` accumulates what each part costs the sim
thread per tick (``tract bench serve`` prints them).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import viser

from app.plots import PlotConfig, PlotPanel
from app.scene import SceneView, SceneViewConfig
from app.session import Costs, Loop, RunConfig, Status
from app.throttle import Throttle
from tract_core.telemetry import TickRecord


@dataclass(frozen=True)
class LiveConfig:
    scene_hz: float = 30.0
    camera_hz: float = 10.0
    camera_scale: int = 2  # policy views are 64 px: upscale for the panel (nearest, so no detail is invented)
    scene: SceneViewConfig = field(default_factory=SceneViewConfig)
    plots: PlotConfig = field(default_factory=PlotConfig)


class LiveView:
    """Scene in the 3-D view; plots and policy cameras in the given GUI containers (tabs)."""

    def __init__(
        self,
        server: viser.ViserServer,
        plots: viser.GuiTabHandle,
        cameras: viser.GuiTabHandle,
        config: LiveConfig | None = None,
    ) -> None:
        self.server = server
        self.config = config or LiveConfig()
        self.scene = SceneView(server, self.config.scene)
        with plots:
            self.plots = PlotPanel(server.gui, self.config.plots)
        self._camera_tab = cameras
        self._cameras: dict[str, viser.GuiImageHandle] = {}
        self._scene_due = Throttle(self.config.scene_hz)
        self._camera_due = Throttle(self.config.camera_hz)
        self.costs = Costs(parts=("plots", "scene", "cameras"))

    def begin(self, loop: Loop, run: RunConfig) -> None:
        env = loop.env
        if env.model is not self.scene.model:
            self.scene.build(env.model, env.data)
        self.scene.update(env.data, None, env.dirt_version, flush=True)
        self.plots.clear()
        self.plots.refresh(force=True)

    def tick(self, loop: Loop, rec: TickRecord) -> None:
        costs = self.costs
        t0 = time.perf_counter()
        self.plots.push(rec)
        self.plots.refresh()
        t1 = time.perf_counter()
        costs.add("plots", t1 - t0)
        if self._scene_due.due():
            self.scene.update(loop.env.data, rec, loop.env.dirt_version)
        t2 = time.perf_counter()
        costs.add("scene", t2 - t1)
        if rec.images and self._camera_due.due():
            self._show_cameras(rec)
        costs.add("cameras", time.perf_counter() - t2)
        costs.ticks += 1

    def end(self, loop: Loop | None, status: Status) -> None:
        if loop is not None:
            self.scene.update(loop.env.data, None, loop.env.dirt_version, flush=True)
        self.plots.refresh(force=True)

    def _show_cameras(self, rec: TickRecord) -> None:
        k = self.config.camera_scale
        for name, image in rec.images.items():
            big = image.repeat(k, axis=0).repeat(k, axis=1)
            handle = self._cameras.get(name)
            if handle is None:
                with self._camera_tab:
                    self._cameras[name] = self.server.gui.add_image(big, label=name, format="jpeg")
            else:
                handle.image = big
