"""rerun's web viewer for one recording, served from the rerun-sdk wheel and bound to 127.0.0.1.

The Python ``serve_web_viewer`` / ``serve_grpc`` bind every interface with no host argument, so the
wheel's ``rerun`` CLI is started instead: ``rerun --serve-web --bind 127.0.0.1 --web-viewer-port P
--port Q FILE.rrd``, then the page ``http://127.0.0.1:P?url=rerun+http://127.0.0.1:Q/proxy``
streams the file. One viewer runs at a time; opening another recording replaces it.
"""

from __future__ import annotations

import atexit
import os
import socket
import subprocess
import threading
import time
from pathlib import Path
from urllib.parse import quote

HOST = "127.0.0.1"


def free_port(host: str = HOST) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def rerun_executable() -> str:
    """The wheel's native binary itself: the ``rerun`` console script is a Python wrapper whose child
    would outlive a terminated wrapper."""
    import rerun_cli

    binary = Path(rerun_cli.__file__).with_name("rerun")
    if not binary.is_file():
        raise FileNotFoundError(f"the rerun viewer binary is missing ({binary}); reinstall rerun-sdk")
    return str(binary)


_RUNNING: set[subprocess.Popen] = set()  # stopped at interpreter exit if nobody closed them


@atexit.register
def _stop_all() -> None:
    for proc in list(_RUNNING):
        proc.kill()


class RerunViewer:
    def __init__(self, startup_timeout: float = 20.0) -> None:
        self.startup_timeout = startup_timeout
        self._proc: subprocess.Popen | None = None
        self._lock = threading.Lock()
        self.recording: Path | None = None
        self.url: str | None = None

    def open(self, path: Path) -> str:
        """Serve ``path`` (replacing the current one) and return the viewer's URL once it answers."""
        with self._lock:
            self._stop()
            web, grpc = free_port(), free_port()
            cmd = [
                rerun_executable(),
                "--serve-web",
                "--bind",
                HOST,
                "--web-viewer-port",
                str(web),
                "--port",
                str(grpc),
                str(path),
            ]
            env = {**os.environ, "RERUN_APP_ONLY": "true"}  # as rerun's own spawn(): no analytics opt-in
            self._proc = subprocess.Popen(
                cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
            _RUNNING.add(self._proc)
            try:
                _wait_listening(web, self._proc, self.startup_timeout)
            except Exception:
                self._stop()
                raise
            proxy = quote(f"rerun+http://{HOST}:{grpc}/proxy", safe="")
            self.recording, self.url = path, f"http://{HOST}:{web}/?url={proxy}"
            return self.url

    def close(self) -> None:
        with self._lock:
            self._stop()

    def _stop(self) -> None:
        if self._proc is not None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
            _RUNNING.discard(self._proc)
            self._proc = None
            self.recording = self.url = None


def _wait_listening(port: int, proc: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"rerun viewer exited with status {proc.returncode}")
        with socket.socket() as s:
            if s.connect_ex((HOST, port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"rerun viewer did not listen on {HOST}:{port} within {timeout:.0f} s")
