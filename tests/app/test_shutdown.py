"""`tract serve` stops as cleanly on SIGTERM (what Docker and systemd send) as on SIGINT.

A serving stack records a run and has rerun's web viewer open on it, with a long step request in
flight: after the signal no child process survives, the recording has its footer and the shutdown
event, and the exit does not wait for the step. Once in this process (``Stack.serve`` in the main
thread, where signals arrive), and once (slow) against a real ``tract serve`` process.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import psutil
import pytest
from polling import wait_for
from rerun.chunk import RrdReader
from standin_loop import make_stack

from app.rerun_viewer import free_port
from app.session import RunConfig
from tract_core.rerun_log import read_series

ROOT = Path(__file__).resolve().parents[2]


def answers(c: httpx.Client) -> bool:
    try:
        return c.get("/api/session").status_code == 200
    except httpx.TransportError:
        return False


def step(c: httpx.Client) -> None:
    """A long step request, the kind a shutdown must not wait for: the shutdown cuts it off."""
    with contextlib.suppress(httpx.TransportError):
        c.post("/api/session/step", json={"n": 900})


def last_event(recording: Path) -> tuple[int, str]:
    """(tick, text) of the recording's last run event; the file must have its footer."""
    RrdReader(recording).store()  # refused for a file without its footer
    events = read_series(recording, "events/run")
    return events["tick"][-1], events["text"][-1][-1]


def test_sigterm_ends_serve_with_an_exit_that_lets_close_run(tmp_path):
    stack = make_stack(tmp_path)
    try:
        stack.session.start(RunConfig(), paused=True)
        stack.session.step(5)
        recording = stack.config.session.recordings / stack.session.status.recording
        stack.viewer.open(recording)
        viewer = psutil.Process(stack.viewer._proc.pid)

        def step_then_terminate() -> None:
            with httpx.Client(base_url=stack.url, timeout=120) as c:
                wait_for(lambda: answers(c), timeout=120)  # uvicorn's signal handlers are in place
                threading.Thread(target=step, args=(c,), daemon=True).start()
                wait_for(lambda: stack.session.status.tick > 5, timeout=60)
                os.kill(os.getpid(), signal.SIGTERM)

        threading.Thread(target=step_then_terminate, daemon=True).start()
        with pytest.raises(SystemExit) as exit_:
            stack.serve()
    finally:
        stack.close()
    assert exit_.value.code == 143 and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    assert not viewer.is_running()
    tick, text = last_event(recording)
    assert text == "server shut down" and tick < 4 + 900  # it did not wait for the step to finish


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_stops_every_child_and_finishes_the_recording(tmp_path, sig, code):
    port = free_port()
    # fmt: off
    cmd = [
        sys.executable, "-m", "tract_core.cli", "serve", "--no-autostart",
        "--port", str(port), "--viser-port", str(free_port()),
        "--recordings", str(tmp_path / "recordings"), "--results", str(tmp_path / "results"),
        "--datasets", str(tmp_path / "data"),
    ]
    # fmt: on
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=120) as c:
            wait_for(lambda: answers(c), timeout=180)
            c.post("/api/teleop/mode").raise_for_status()
            wait_for(lambda: c.get("/api/session").json()["tick"] >= 45, timeout=120)
            name = c.get("/api/session").json()["recording"]
            c.post(f"/api/recordings/{name}/viewer").raise_for_status()
            children = psutil.Process(proc.pid).children(recursive=True)
            assert children  # the viewer
            paused = c.post("/api/session/pause").json()["tick"]
            threading.Thread(target=step, args=(c,), daemon=True).start()
            wait_for(lambda: c.get("/api/session").json()["tick"] > paused, timeout=120)
            proc.send_signal(sig)
            assert proc.wait(timeout=300) == code
    finally:
        proc.kill()
        proc.wait()
    _, alive = psutil.wait_procs(children, timeout=5)
    assert alive == []
    tick, text = last_event(tmp_path / "recordings" / name)
    assert text == "server shut down" and tick < paused + 900  # it did not wait for the step
