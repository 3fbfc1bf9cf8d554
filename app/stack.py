"""One dashboard process: viser, the session and its listeners, the FastAPI app, uvicorn.

Both ports are checked by binding them before anything starts, and viser's port is verified after
it started (``ViserServer`` silently moves to the next free port otherwise): a taken port is a
one-line :class:`~tract_core.errors.UsageError`, never a move. The FastAPI socket is bound here
and handed to uvicorn, so nothing can take it in between.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import threading
from dataclasses import dataclass, field
from pathlib import Path

import uvicorn
import viser

from app.gui import ControlPanel
from app.live import LiveConfig, LiveView
from app.loops import Catalog
from app.rerun_viewer import RerunViewer
from app.review import review_router
from app.server import create_app
from app.session import LoopFactory, RunConfig, Session, SessionConfig, Speed
from app.teleop import Teleop, TeleopAppConfig
from app.teleop_api import teleop_router
from app.teleop_panel import attach
from tract_core.errors import UsageError


@dataclass(frozen=True)
class ServeConfig:
    host: str = "127.0.0.1"
    port: int = 8000
    viser_port: int = 8080
    run: RunConfig = field(default_factory=RunConfig)
    autostart: bool = True
    speed: Speed = Speed.REALTIME
    results: Path = Path("results")
    session: SessionConfig = field(default_factory=SessionConfig)
    live: LiveConfig = field(default_factory=LiveConfig)
    teleop: TeleopAppConfig = field(default_factory=TeleopAppConfig)
    review_blinded: bool = True


def bind(host: str, port: int, flag: str) -> socket.socket:
    """A listening socket on (host, port), or a UsageError naming the flag that changes it."""
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is free; a listener is not
    try:
        sock.bind((host, port))
        sock.listen(128)
    except OSError as exc:
        sock.close()
        reason = exc.strerror or str(exc)
        raise UsageError(f"cannot listen on {host}:{port} ({reason}); choose another with {flag}") from exc
    return sock


def start_viser(host: str, port: int) -> viser.ViserServer:
    bind(host, port, "--viser-port").close()
    server = viser.ViserServer(host=host, port=port, label="tract", verbose=False)
    if server.get_port() != port:  # taken between the check and viser's bind
        moved = server.get_port()
        server.stop()
        raise UsageError(f"viser port {port} on {host} is taken (viser moved to {moved}); use --viser-port")
    return server


SHUTDOWN_GRACE_S = 5.0  # [s] requests still running at a shutdown get this long, then are cancelled


def _terminated(sig: int, _frame: object) -> None:
    raise SystemExit(128 + sig)


class Stack:
    """Everything ``tract serve`` runs; ``close()`` stops it all (the sim thread, viser, rerun)."""

    def __init__(self, config: ServeConfig, factory: LoopFactory, catalog: Catalog | None = None) -> None:
        self.config = c = config
        self.catalog = catalog or Catalog()
        self._sock = bind(c.host, c.port, "--port")
        try:
            self.viser = start_viser(c.host, c.viser_port)
        except Exception:
            self._sock.close()
            raise
        self.viser.scene.set_up_direction("+z")
        # no share button: it would open a tunnel to viser's public relay
        self.viser.gui.configure_theme(
            control_layout="fixed", control_width="large", show_share_button=False, show_logo=False
        )
        self.viser.initial_camera.position = (1.25, -0.85, 0.75)
        self.viser.initial_camera.look_at = (0.45, 0.0, 0.12)
        self.teleop = Teleop(c.teleop)
        self.session = Session(self.teleop.factory(factory), c.session, run=c.run)
        tabs = self.viser.gui.add_tab_group()
        plots, cameras, run, teleop = (tabs.add_tab(n) for n in ("Plots", "Cameras", "Run", "Teleop"))
        self.live = LiveView(self.viser, plots, cameras, c.live)
        with run:
            self.controls = ControlPanel(self.viser, self.session, self.catalog)
        self.session.add_listener(self.live)
        self.session.add_listener(self.controls)
        with teleop:
            self.teleop_panel = attach(self.teleop, self.viser, self.session)
        self.viewer = RerunViewer()
        self.app = create_app(
            self.session,
            self.catalog,
            viser_port=c.viser_port,
            recordings=c.session.recordings,
            results=c.results,
            viewer=self.viewer,
        )
        self.app.include_router(teleop_router(self.teleop))
        recordings = c.session.recordings
        self.app.include_router(
            review_router(
                c.results,
                recordings,
                recordings / "reviews.sqlite",
                blinded=c.review_blinded,
                viewer=self.viewer,
                live=self.session.live_recording,
            )
        )
        self._server = uvicorn.Server(
            uvicorn.Config(
                self.app, log_level="warning", lifespan="off", timeout_graceful_shutdown=SHUTDOWN_GRACE_S
            )
        )
        self._thread: threading.Thread | None = None
        self.session.set_speed(c.speed)

    @property
    def url(self) -> str:
        return f"http://{self.config.host}:{self.config.port}"

    def autostart(self) -> None:
        """Start the configured run when the first viser client (the page's 3-D view) connects, so
        that whoever opens the page sees it from its first tick; a run that cannot start leaves its
        reason in the status."""
        first = threading.Lock()

        def connected(_: viser.ClientHandle) -> None:
            if first.acquire(blocking=False):  # only the first client; never released
                threading.Thread(target=self._start_configured, name="tract-autostart", daemon=True).start()

        self.viser.on_client_connect(connected)

    def _start_configured(self) -> None:
        with contextlib.suppress(Exception):  # the reason is in the status
            self.session.start(self.config.run)

    def serve(self) -> None:
        """Serve until SIGINT or SIGTERM (blocking); either ends in an exception, so that the caller's
        ``finally: close()`` runs.

        uvicorn re-raises the signal once it has stopped: SIGINT's default handler raises
        KeyboardInterrupt, SIGTERM's would end the process there, before any cleanup (a rerun viewer
        left running, a recording without its footer), so SIGTERM becomes ``SystemExit(143)``.
        """
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGTERM, _terminated) if main else None
        try:
            self._server.run(sockets=[self._sock])
        finally:
            if main:
                signal.signal(signal.SIGTERM, previous)

    def serve_in_thread(self) -> None:
        self._thread = threading.Thread(target=self.serve, name="tract-http", daemon=True)
        self._thread.start()
        while not self._server.started:
            if not self._thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            threading.Event().wait(0.02)

    def close(self) -> None:
        self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.session.close()
        self.viewer.close()
        self.viser.stop()
        self._sock.close()
