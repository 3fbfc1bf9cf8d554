"""`tract bench soak`: a real `tract serve` under a page's polling for ``--minutes``, its memory and errors.

The server is a `tract serve` process on free loopback ports with its own recordings, results and
datasets folders, running its default T_F episode in real time. Attached: one headless viser tab
(app.bench's, decoding every message) and three pollers at the page's rates or faster —
``/api/session`` every 0.25 s (which starts a fresh episode whenever one has ended, so the run
never idles), ``/api/recordings`` every 1 s and ``/api/results/latest`` every 1 s. Reported: the
server's RSS after the first minute and at the end (the first minute holds the one-off allocations:
checkpoint, renderer, viser scene), its peak, the episodes run, every status seen per route and the
server errors (5xx), and how SIGTERM ended it (exit code, children left).
"""

from __future__ import annotations

import argparse
import collections
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import psutil

from app.bench import _Tab
from app.rerun_viewer import free_port
from tract_core.errors import UsageError

POLLS: dict[str, float] = {"/api/session": 0.25, "/api/recordings": 1.0, "/api/results/latest": 1.0}
ENDED = ("ended", "failed")  # session states after which the poller starts a fresh episode
SAMPLE_S = 10.0  # RSS sampling period
WARM_S = 60.0  # RSS after this is the baseline


def _serve(root: Path, port: int, viser: int) -> subprocess.Popen:
    dirs = [f"--{d}={root / d}" for d in ("recordings", "results", "datasets")]
    cmd = [sys.executable, "-m", "tract_core.cli", "serve", f"--port={port}", f"--viser-port={viser}", *dirs]
    return subprocess.Popen(cmd, cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def wait_until_serving(url: str, proc: subprocess.Popen, timeout: float = 300.0) -> None:
    """Return once the ``tract serve`` at ``url`` (process ``proc``) answers; UsageError if it exits
    or does not answer within ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            httpx.get(f"{url}/api/session", timeout=5).raise_for_status()
            return
        except httpx.HTTPError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise UsageError("tract serve did not start") from None
            time.sleep(1)


def _poll(url: str, route: str, period: float, stop: threading.Event, seen: dict, episodes: list) -> None:
    with httpx.Client(base_url=url, timeout=60) as client:
        while not stop.wait(period):
            try:
                r = client.get(route)
            except httpx.HTTPError as exc:
                seen[route][type(exc).__name__] += 1
                continue
            seen[route][str(r.status_code)] += 1
            ended = route == "/api/session" and r.status_code == 200 and r.json()["state"] in ENDED
            if ended and client.post("/api/session/start", json={}).status_code == 200:
                episodes.append(time.monotonic())


def bench_soak(args: argparse.Namespace) -> dict:
    if args.minutes <= 0:
        raise UsageError("--minutes must be > 0")
    port, viser = free_port(), free_port()
    url = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="tract-soak-") as tmp:
        proc = _serve(Path(tmp), port, viser)
        server = psutil.Process(proc.pid)
        try:
            wait_until_serving(url, proc)
            tab = _Tab(viser)
            stop = threading.Event()
            seen: dict[str, collections.Counter] = {r: collections.Counter() for r in POLLS}
            episodes: list[float] = []
            pollers = [
                threading.Thread(target=_poll, args=(url, r, p, stop, seen, episodes), daemon=True)
                for r, p in POLLS.items()
            ]
            for t in pollers:
                t.start()
            t0, rss = time.monotonic(), []
            while (elapsed := time.monotonic() - t0) < args.minutes * 60:
                rss.append((elapsed, server.memory_info().rss / 2**20))
                time.sleep(SAMPLE_S)
            rss.append((time.monotonic() - t0, server.memory_info().rss / 2**20))
            stop.set()
            for t in pollers:
                t.join(70)
            tab.close()
            children = [c.pid for c in server.children(recursive=True)]
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                code = proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                code = proc.wait()
    survivors = [pid for pid in children if psutil.pid_exists(pid)]
    warm = next((mb for s, mb in rss if s >= WARM_S), rss[-1][1])
    return {
        "minutes": args.minutes,
        "rss_mb": {
            "after_first_minute": round(warm, 1),
            "end": round(rss[-1][1], 1),
            "peak": round(max(mb for _, mb in rss), 1),
            "growth_per_minute_after_first": round(
                (rss[-1][1] - warm) / max(args.minutes - WARM_S / 60, 1e-9), 2
            ),
        },
        "episodes_started": len(episodes) + 1,  # the autostarted one and each restart
        "websocket": {"messages": tab.messages, "mb": round(tab.bytes / 2**20, 1)},
        "responses": {r: dict(c) for r, c in seen.items()},
        "server_errors": sum(n for c in seen.values() for k, n in c.items() if k.startswith("5")),
        "sigterm": {"exit_code": code, "children_left": survivors},
    }
