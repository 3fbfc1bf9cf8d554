"""`tract bench serve`: the dashboard's per-tick budget, measured in the real `tract serve` stack.

The stack runs on free loopback ports with one headless browser client attached (it receives and
decodes every message, as an open tab does) and a T_F run of the control loop. The policy is the
shipped TRACT checkpoint when there is one, else a freshly initialised model of the same size:
its cost does not depend on the weights, but its motion does, so the JSON says which ran.

Reported: ticks/s as fast as possible and in real time (target 30); per-tick wall milliseconds of
the control loop (policy + env step: 1 kHz physics and 60 Hz policy cameras), of the policy alone,
of rerun logging, of the board image, of the viser scene, plots and camera panel; the sim thread's
CPU time per tick (what a tick costs with a core to itself) and the whole process's (viser's
encoder, uvicorn, rerun's writer and the headless tab's decoding included); the latency from a GUI
click (sent over the websocket like the browser does) to the session applying it; RSS before and
after the timed run.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

import psutil

from app.loops import Catalog
from app.rerun_viewer import free_port
from app.session import RunConfig, SessionConfig, Speed, State
from app.stack import ServeConfig, Stack
from app.viser_client import click, connect, decode
from tract_core.errors import UsageError

WARMUP = 30  # ticks before timing (first renders, JIT-free but cache-cold)
MAX_TICKS = 300
REALTIME_S = 5.0
CLICKS = 10


class TimedPolicy:
    """Delegates to a policy and adds up the wall time of its observe/generate calls."""

    def __init__(self, policy) -> None:
        self.policy = policy
        self.horizon, self.uses_phase, self.routed = policy.horizon, policy.uses_phase, policy.routed
        self.seconds = 0.0
        self.calls = 0

    def reset(self) -> None:
        self.policy.reset()

    def observe(self, obs, exec_history, prev_phase):
        t0 = time.perf_counter()
        out = self.policy.observe(obs, exec_history, prev_phase)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return out

    def generate(self, phase):
        t0 = time.perf_counter()
        out = self.policy.generate(phase)
        self.seconds += time.perf_counter() - t0
        return out


class _Tab:
    """A headless browser tab on its own thread: drains every message until stopped."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.messages = 0
        self.bytes = 0
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(
            target=self._loop.run_until_complete, args=(self._run(),), daemon=True
        )
        self._thread.start()
        self._ready.wait(30)

    async def _run(self) -> None:
        self._stop = asyncio.Event()
        self.ws = await connect(self.port)
        self._ready.set()
        while not self._stop.is_set():
            try:
                frame = await asyncio.wait_for(self.ws.recv(), 0.1)
            except TimeoutError:
                continue
            self.bytes += len(frame)
            self.messages += len(decode(frame))
        await self.ws.close()

    def click(self, uuid: str, value: str) -> None:
        asyncio.run_coroutine_threadsafe(click(self.ws, uuid, value), self._loop).result(10)

    def close(self) -> None:
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10)


def _policy(catalog: Catalog):
    """The catalog's TRACT checkpoint (loaded with its world checked), else a random-init model."""
    from tract_core.eval.checkpoints import load_policy
    from tract_core.policy.config import PolicyConfig
    from tract_core.policy.model import build_model
    from tract_core.policy.runtime_policy import TractPolicy

    try:
        path = catalog.resolve(RunConfig(variant="TF"))
    except UsageError:
        cfg = PolicyConfig()
        return TractPolicy(
            build_model(cfg), cfg, device="cpu"
        ), "random-init tract (no checkpoint: timing only)"
    return load_policy(path, device="cpu").policy, f"checkpoint {path.name}"


def _thread_cpu(proc: psutil.Process, session) -> float:
    """CPU seconds the sim thread has used (wall times above include waiting for a core)."""
    native = session._thread.native_id
    return next(t.user_time + t.system_time for t in proc.threads() if t.id == native)


def _round(x: float) -> float:
    return round(float(x), 3)


def _wait(predicate, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError("the session did not get there in time")
        time.sleep(0.001)


def bench_serve(args: argparse.Namespace) -> dict:
    from tract_core.runtime import ControlLoop
    from tract_core.sim.env import EnvConfig, WipeEnv

    policy, policy_name = _policy(Catalog())
    timed = TimedPolicy(policy)
    env_config = EnvConfig(image_size=args.image_size, cameras=policy.cfg.cameras)

    def factory(run: RunConfig) -> ControlLoop:
        return ControlLoop(WipeEnv(env_config), timed, variant=run.variant)

    proc = psutil.Process(os.getpid())
    with tempfile.TemporaryDirectory(prefix="tract-bench-") as tmp:
        config = ServeConfig(
            port=free_port(), viser_port=free_port(), session=SessionConfig(recordings=Path(tmp))
        )
        stack = Stack(config, factory)
        stack.serve_in_thread()
        session = stack.session
        tab = _Tab(config.viser_port)
        try:
            session.set_speed(Speed.MAX)
            session.start(RunConfig("TF", seed=args.seed, friction=args.friction))
            _wait(lambda: session.status.tick >= WARMUP, 600)
            session.pause()
            for costs in (session.costs, stack.live.costs):
                costs.clear()
            timed.seconds, timed.calls = 0.0, 0
            rss0 = proc.memory_info().rss
            tick0 = session.status.tick
            sim0, cpu0 = _thread_cpu(proc, session), proc.cpu_times()
            t0 = time.perf_counter()
            session.resume()
            _wait(
                lambda: session.status.tick >= tick0 + MAX_TICKS or session.status.state != State.RUNNING, 600
            )
            wall = time.perf_counter() - t0
            ticks = session.status.tick - tick0
            sim_cpu, cpu1 = _thread_cpu(proc, session) - sim0, proc.cpu_times()
            process_cpu = (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system)
            rss1 = proc.memory_info().rss
            loop_ms = session.costs.per_tick_ms()
            live_ms = stack.live.costs.per_tick_ms()
            policy_ms = 1e3 * timed.seconds / max(timed.calls, 1)

            session.set_speed(Speed.REALTIME)
            tick1, s1, w1 = session.status.tick, session.status.sim_time, time.perf_counter()
            time.sleep(REALTIME_S)
            st = session.status
            rt_wall = time.perf_counter() - w1
            realtime = {
                "ticks_per_s": _round((st.tick - tick1) / rt_wall),
                "sim_time_per_wall_time": _round((st.sim_time - s1) / rt_wall),
            }

            uuid = stack.controls.controls._impl.uuid
            latency = []
            for _ in range(CLICKS):
                for label, state in (("Pause", State.PAUSED), ("Resume", State.RUNNING)):
                    c0 = time.perf_counter()
                    tab.click(uuid, label)
                    _wait(lambda state=state: session.status.state == state, 30)
                    latency.append(1e3 * (time.perf_counter() - c0))
            final_state, reason = session.status.state, session.status.reason
        finally:
            tab.close()
            stack.close()
    r = _round
    return {
        "policy": policy_name,
        "variant": "TF",
        "seed": args.seed,
        "friction": args.friction,
        "max_speed": {
            "ticks": ticks,
            "ticks_per_s": r(ticks / wall),
            "realtime_factor": r(ticks / wall / 30.0),
        },
        "realtime": realtime,
        "per_tick_ms": {
            "control_loop": r(loop_ms["loop"]),
            "of_which_policy": r(policy_ms),
            "rerun_logging": r(loop_ms["rerun"]),
            "board_image": r(loop_ms["board_render"]),
            "viser_scene": r(live_ms["scene"]),
            "viser_plots": r(live_ms["plots"]),
            "viser_cameras": r(live_ms["cameras"]),
            "all_listeners": r(loop_ms["listeners"]),
            "sim_thread_cpu": r(1e3 * sim_cpu / max(ticks, 1)),
            "process_cpu_all_threads": r(1e3 * process_cpu / max(ticks, 1)),
        },
        "gui_click_to_applied_ms": {
            "p50": r(statistics.median(latency)),
            "max": r(max(latency)),
            "n": len(latency),
        },
        "browser_tab": {"messages": tab.messages, "megabytes": r(tab.bytes / 1e6)},
        "rss_mb": {"before": r(rss0 / 2**20), "after": r(rss1 / 2**20)},
        "ended": {"state": str(final_state), "reason": reason},
        "cpu_count": os.cpu_count(),
        "load_average_1min": r(os.getloadavg()[0]),
        "note": "shared machine: one short run, not a promise",
    }
