"""The live run: one sim thread drives a control loop; every control request is a command it runs.

Requests (start, pause, resume, step, reset, speed, rate) are queued and executed by the sim thread
between two ticks, so they are serialised with each other and with the physics, and a request
takes effect at the next tick boundary. The thread hands each :class:`TickRecord` to the listeners
(viser scene and plots) and to the run's :class:`~tract_core.rerun_log.RunRecorder`. A loop that
raises, diverges or produces a non-finite pose ends its run with a reason; the session (and the
server around it) keeps going.

Real-time pacing shows sim time at ``rate`` sim seconds per wall second (0.25-1, the status's
``rate``, set by :meth:`Session.set_rate`): tick t is due at :func:`pace_deadline`, counted from an
anchor that each resume, speed or rate change moves to now, so a change never makes up for the past.

A policy run is watched by the evaluation's :class:`~tract_core.eval.judge.TrialJudge`: it ends
where an evaluation trial would (time limit, stall, tool returned, divergence), and its
:class:`~tract_core.eval.judge.Verdict` goes into the status and the recording (``events/verdict``).
A loop with ``judged = False`` (teleop: the operator ends it) runs until it is done.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from tract_core.eval.judge import TrialJudge, Verdict
from tract_core.rerun_log import RecorderConfig, RunRecorder, default_path
from tract_core.telemetry import TickRecord

T = TypeVar("T")


class Loop(Protocol):
    """What the session drives: the runtime's ``ControlLoop`` or anything with its surface.

    ``env`` is a :class:`~tract_core.sim.env.WipeEnv` (``model``, ``data``, ``dirt_version``,
    ``render_board()``, ``close()``); the dashboard draws it, never steps it. The session owns the
    loop: it closes the env from the sim thread when the loop is replaced or the session closes.
    """

    env: Any
    done: bool
    done_reason: str | None

    def reset(self, seed: int, friction: str, scene: str) -> Any: ...
    def tick(self) -> TickRecord: ...


class Listener(Protocol):
    """Called from the sim thread: keep it cheap, it is part of every tick."""

    def begin(self, loop: Loop, run: RunConfig) -> None: ...  # a run starts (after the loop's reset)
    def tick(self, loop: Loop, rec: TickRecord) -> None: ...
    def end(self, loop: Loop | None, status: Status) -> None: ...  # the run ended, failed or did not start


class State(StrEnum):
    IDLE = "idle"  # no run yet
    RUNNING = "running"
    PAUSED = "paused"
    ENDED = "ended"  # the episode finished (terminated or truncated)
    FAILED = "failed"  # the loop raised, diverged or produced non-finite values


class Speed(StrEnum):
    REALTIME = "realtime"  # sim time follows wall time at the status's rate
    MAX = "max"  # as fast as possible


MIN_RATE, MAX_RATE = 0.25, 1.0  # [sim s per wall s] the rates real-time pacing offers


def check_rate(rate: float) -> float:
    """``rate`` if real-time pacing can run at it, else an :class:`InvalidRequest` saying why."""
    if not MIN_RATE <= rate <= MAX_RATE:  # NaN fails both comparisons
        raise InvalidRequest(f"rate must be {MIN_RATE}..{MAX_RATE} sim seconds per wall second, got {rate}")
    return float(rate)


def pace_deadline(anchor: tuple[float, float], sim_time: float, rate: float) -> float:
    """The wall time at which sim time ``sim_time`` is due: w0 + (t - t0) / rate from the anchor (w0, t0)."""
    wall0, sim0 = anchor
    return wall0 + (sim_time - sim0) / rate


@dataclass(frozen=True)
class RunConfig:
    variant: str = "TF"
    checkpoint: str | None = None
    seed: int = 0
    friction: str = "nominal"
    scene: str = "fixed"  # tract_core.world.SCENES


@dataclass(frozen=True)
class Status:
    state: State = State.IDLE
    run: RunConfig = field(default_factory=RunConfig)
    speed: Speed = Speed.REALTIME
    rate: float = 1.0  # [sim s per wall s] of real-time pacing (MIN_RATE..MAX_RATE)
    tick: int = -1
    sim_time: float = 0.0
    reason: str | None = None  # why the run ended or failed, or why a start failed
    recording: str | None = None  # file name under the recordings directory
    tick_rate: float = 0.0  # achieved ticks per wall-clock second, over the last 30 ticks
    verdict: Verdict | None = None  # how the run ended, as the evaluation judges it (a judged run that ended)


@dataclass(frozen=True)
class SessionConfig:
    recordings: Path = Path("recordings")
    record: bool = True
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    rate: float = 1.0  # [sim s per wall s] the real-time pacing's rate until set_rate changes it
    request_timeout: float = 180.0  # [s] a request waits this long for the sim thread (loop builds included)


LoopFactory = Callable[[RunConfig], Loop]


@dataclass
class Costs:
    """Sim-thread seconds spent per part, and how many ticks they cover (``tract bench serve``)."""

    parts: tuple[str, ...]
    ticks: int = 0
    seconds: dict[str, float] = field(default_factory=dict)

    def add(self, part: str, seconds: float) -> None:
        self.seconds[part] = self.seconds.get(part, 0.0) + seconds

    def per_tick_ms(self) -> dict[str, float]:
        return {k: 1e3 * self.seconds.get(k, 0.0) / max(self.ticks, 1) for k in self.parts}

    def clear(self) -> None:
        self.ticks = 0
        self.seconds.clear()


class Session:
    """Owns the sim thread. Public methods block until the sim thread has applied them.

    ``run`` holds the settings before the first start (`tract serve`'s defaults): a reset, the
    teleop loop and a start that leaves the scene out take them from the current run.
    """

    def __init__(
        self,
        factory: LoopFactory,
        config: SessionConfig | None = None,
        listeners: Sequence[Listener] = (),
        run: RunConfig | None = None,
    ) -> None:
        self.config = config or SessionConfig()
        self._factory = factory
        self._listeners = list(listeners)
        self._commands: queue.SimpleQueue[tuple[Callable[[], Any], Future]] = queue.SimpleQueue()
        self._status = Status(run=run or RunConfig(), rate=check_rate(self.config.rate))
        self._loop: Loop | None = None
        self._loop_key: tuple[str, str | None] | None = None
        self._recorder: RunRecorder | None = None
        self._judge: TrialJudge | None = None
        self._latest: TickRecord | None = None
        self._steps = 0  # ticks still to run while paused
        self._deadline = 0.0  # wall-clock time of the next tick in real-time mode
        self._anchor = (0.0, 0.0)  # (wall, sim) times that real-time pacing counts from
        self._walls: deque[float] = deque(maxlen=31)  # wall times of the last ticks, for tick_rate
        self._step_done: Future = Future()
        self._closed = False
        self.costs = Costs(parts=("loop", "judge", "rerun", "board_render", "listeners"))
        self._thread = threading.Thread(target=self._run, name="tract-sim", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- requests
    @property
    def status(self) -> Status:
        return self._status

    @property
    def latest(self) -> TickRecord | None:
        return self._latest

    def live_recording(self, path: Path) -> RunRecorder | None:
        """The recorder writing ``path``, if that is the current run's recording (any thread may read
        its ``sent_images`` / ``sent_events``: the review serves the live run from them)."""
        recorder = self._recorder
        if recorder is None or recorder.path.resolve() != Path(path).resolve():
            return None
        return recorder

    def add_listener(self, listener: Listener) -> None:
        self._call(lambda: self._listeners.append(listener))

    def start(self, run: RunConfig, paused: bool = False) -> Status:
        """(Re)build the loop if variant or checkpoint changed, reset it, start a new recording."""
        return self._call(lambda: self._start(run, paused))

    def reset(self, run: RunConfig | None = None) -> Status:
        """A fresh episode with ``run`` (default: the current settings), paused at its first tick."""
        return self._call(lambda: self._start(run or self._status.run, paused=True))

    def pause(self) -> Status:
        return self._call(lambda: self._set_state(State.PAUSED, from_states=(State.RUNNING,)))

    def resume(self) -> Status:
        return self._call(lambda: self._set_state(State.RUNNING, from_states=(State.PAUSED,)))

    def step(self, n: int = 1) -> Status:
        """Run ``n`` ticks from a paused run, then stay paused; returns after the last one."""
        done: Future = Future()
        self._call(lambda: self._queue_steps(n, done))
        done.result(timeout=self.config.request_timeout + n)
        return self._status

    def set_speed(self, speed: Speed) -> Status:
        return self._call(lambda: self._set_speed(Speed(speed)))

    def set_rate(self, rate: float) -> Status:
        """Real-time pacing at ``rate`` sim seconds per wall second (MIN_RATE..MAX_RATE)."""
        return self._call(lambda: self._set_rate(check_rate(rate)))

    def close(self) -> None:
        if self._closed:
            return
        self._call(self._shutdown)
        self._thread.join(timeout=10.0)

    # ---------------------------------------------------------------- sim thread
    def _call(self, fn: Callable[[], T]) -> T:
        if self._closed:
            raise RuntimeError("session is closed")
        fut: Future = Future()
        self._commands.put((fn, fut))
        return fut.result(timeout=self.config.request_timeout)

    def _run(self) -> None:
        while not self._closed:
            self._drain(self._wait_time())
            if self._closed:
                break
            if self._due():
                self._tick()

    def _due(self) -> bool:
        st = self._status
        if self._steps > 0:
            return True
        if st.state is not State.RUNNING:
            return False
        return st.speed is Speed.MAX or time.perf_counter() >= self._deadline

    def _wait_time(self) -> float | None:
        """How long to wait for a request before the next tick (None: until one arrives)."""
        st = self._status
        if st.state is State.RUNNING:
            if st.speed is Speed.MAX:
                return 0.0
            return max(0.0, self._deadline - time.perf_counter())
        return 0.0 if self._steps > 0 else None

    def _drain(self, timeout: float | None) -> None:
        try:
            item = self._commands.get(timeout=timeout) if timeout != 0.0 else self._commands.get_nowait()
        except queue.Empty:
            return
        while True:
            fn, fut = item
            try:
                fut.set_result(fn())
            except Exception as exc:  # a bad request must not take the sim thread down
                fut.set_exception(exc)
            try:
                item = self._commands.get_nowait()
            except queue.Empty:
                return

    def _tick(self) -> None:
        loop, costs = self._loop, self.costs
        assert loop is not None
        try:
            t0 = time.perf_counter()
            rec = loop.tick()
            t1 = time.perf_counter()
            costs.add("loop", t1 - t0)
            bad = _non_finite(rec)
            if bad:
                raise FloatingPointError(f"non-finite {bad} at tick {rec.tick}")
            self._latest = rec
            end = None
            if self._judge is not None:
                end = self._judge.update(rec, loop.done, loop.done_reason, loop.info)
            t2 = time.perf_counter()
            costs.add("judge", t2 - t1)
            t1 = t2
            board = None
            if (end is not None and self._judge is not None) or (
                self._recorder is not None and self._recorder.board_due(rec.tick)
            ):
                board = loop.env.render_board()
            if self._recorder is not None:
                t2 = time.perf_counter()
                self._recorder.log(rec, board=board)
                t3 = time.perf_counter()
                costs.add("board_render", t2 - t1)
                costs.add("rerun", t3 - t2)
                t1 = t3
            for listener in self._listeners:
                listener.tick(loop, rec)
            costs.add("listeners", time.perf_counter() - t1)
            if end is None and loop.done:  # an unjudged run, or one a listener ended (teleop's idle timeout)
                end = loop.done_reason or "episode finished"
            costs.ticks += 1
        except Exception as exc:
            self._finish(State.FAILED, f"{type(exc).__name__}: {exc}")
            return
        now = time.perf_counter()
        walls = self._walls
        walls.append(now)
        rate = (len(walls) - 1) / (walls[-1] - walls[0]) if len(walls) > 1 else 0.0
        self._set(tick=rec.tick, sim_time=rec.time_s, tick_rate=rate)
        self._pace(rec.time_s, now)
        if self._steps > 0:
            self._steps -= 1
            if self._steps == 0:
                self._step_done.set_result(None)
        if end is not None:
            verdict = None
            if self._judge is not None:
                verdict = self._judge.verdict(end, board, loop.env.tool_rest_error())
            self._finish(State.FAILED if end == "diverged" else State.ENDED, end, verdict)

    def _pace(self, sim_time: float, now: float) -> None:
        """Real time: the next tick is due at :func:`pace_deadline`; a late one rebases rather than bursts."""
        self._deadline = pace_deadline(self._anchor, sim_time, self._status.rate)
        if self._deadline < now - 0.25:
            self._rebase(sim_time)

    def _rebase(self, sim_time: float) -> None:
        self._anchor = (time.perf_counter(), sim_time)
        self._deadline = self._anchor[0]

    # ---------------------------------------------------------------- commands (sim thread only)
    def _start(self, run: RunConfig, paused: bool) -> Status:
        self._close_recording(None)
        self._steps = 0
        key = (run.variant, run.checkpoint)
        try:
            if self._loop is None or key != self._loop_key:
                self._drop_loop()
                self._loop = self._factory(run)
                self._loop_key = key
            self._loop.reset(seed=run.seed, friction=run.friction, scene=run.scene)
        except Exception as exc:
            reason = f"could not start {run.variant}: {exc}"
            self._status = Status(state=State.FAILED, run=run, reason=reason, **self._pacing())
            self._notify_end()
            raise
        self._judge = None
        if getattr(self._loop, "judged", True):
            env = self._loop.env
            self._judge = TrialJudge(tick_hz=env.config.tick_hz)
            self._judge.start(env.render_board())
        recording = None
        if self.config.record:
            path = default_path(self.config.recordings, run.variant, run.seed)
            self._recorder = RunRecorder(path, self.config.recorder, keep_sent=True)
            self._recorder.event(
                f"start {run.variant} seed={run.seed} friction={run.friction} scene={run.scene}"
            )
            recording = path.name
        for listener in self._listeners:
            listener.begin(self._loop, run)
        self._latest = None
        self._rebase(0.0)
        self._walls.clear()
        self._status = Status(
            state=State.PAUSED if paused else State.RUNNING,
            run=run,
            recording=recording,
            **self._pacing(),
        )
        return self._status

    def _set_state(self, state: State, from_states: tuple[State, ...]) -> Status:
        if self._status.state not in from_states:
            raise InvalidRequest(f"cannot go to {state} from {self._status.state}")
        if state is State.RUNNING:
            self._rebase(self._status.sim_time)
            self._walls.clear()
        return self._set(state=state)

    def _pacing(self) -> dict[str, Any]:
        """The status fields a new run keeps from the last one."""
        return {"speed": self._status.speed, "rate": self._status.rate}

    def _set_speed(self, speed: Speed) -> Status:
        self._rebase(self._status.sim_time)
        return self._set(speed=speed)

    def _set_rate(self, rate: float) -> Status:
        self._rebase(self._status.sim_time)  # the new rate counts from now, not from the run's start
        return self._set(rate=rate)

    def _queue_steps(self, n: int, done: Future) -> None:
        if self._status.state is not State.PAUSED:
            raise InvalidRequest(f"step needs a paused run, the session is {self._status.state}")
        if self._steps > 0:  # one waiter at a time: a queue of steps would hold a shutdown behind it
            raise InvalidRequest(f"a step is in progress ({self._steps} ticks to go)")
        if n < 1:
            raise InvalidRequest("step count must be >= 1")
        self._steps = n
        self._step_done = done

    def _finish(self, state: State, reason: str, verdict: Verdict | None = None) -> None:
        if verdict is not None and self._recorder is not None:
            level = "INFO" if verdict.success else "WARN"
            self._recorder.event(verdict.summary(), level=level, category="verdict")
        self._close_recording(f"run {state}: {reason}")
        self._judge = None
        self._end_steps()
        self._set(state=state, reason=reason, verdict=verdict)
        self._notify_end()

    def _end_steps(self) -> None:
        """A step request in progress returns now (its run ended, or the session closes)."""
        if self._steps > 0:
            self._steps = 0
            self._step_done.set_result(None)

    def _notify_end(self) -> None:
        for listener in self._listeners:
            try:
                listener.end(self._loop, self._status)
            except Exception as exc:  # the run is over already; keep the reason it ended for
                self._set(reason=f"{self._status.reason} (and a listener failed: {exc})")

    def _close_recording(self, event: str | None) -> None:
        """Finish the run's recording; one without a tick (a reset before the run ran) is deleted,
        so that it is not listed, nor offered for review."""
        rec = self._recorder
        if rec is not None:
            if rec.empty:
                rec.close()
                rec.path.unlink(missing_ok=True)
            else:
                if event:
                    rec.event(event, level="ERROR" if "failed" in event else "INFO")
                rec.close()
            self._recorder = None

    def _set(self, **changes: Any) -> Status:
        self._status = replace(self._status, **changes)
        return self._status

    def _drop_loop(self) -> None:
        """Close the env here, in the sim thread: its GL context is current in this thread only."""
        if self._loop is not None:
            self._loop.env.close()
        self._loop, self._loop_key = None, None

    def _shutdown(self) -> None:
        self._end_steps()
        self._close_recording("server shut down")
        self._drop_loop()
        self._closed = True


class InvalidRequest(ValueError):
    """A request that does not fit the session's current state (the API answers 409)."""


def _non_finite(rec: TickRecord) -> str | None:
    for name in ("command", "ee_pose", "attractor_pose"):
        v = getattr(rec, name)
        if v is not None and not np.all(np.isfinite(v)):
            return name
    return None
