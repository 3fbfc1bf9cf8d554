"""One whole demonstration recorded in headless Chromium with the real controls only (issue 14).

An operator script drives the viser tab as a person would: pointer clicks in the 3-D view (the click
ray meets the horizontal plane at the target's height), the key shortcuts (U / M height by the step,
G gripper, N next phase, P run / pause, X stop) and the panel's buttons and step select; no JSON API
call and no Python call into teleop. The test reads state only to wait (sim time) and to judge. It
aims paused and runs to move, pausing as soon as the arm is there: the evaluation's stall rule fails
a trial after 5 s of sim time without progress, and the page takes seconds per key press here.

The plan comes from the scripted expert's episode for the seed (:func:`waypoints`): where it closes
the gripper (the grasp), how high it lifts, the wiping height and columns of its strokes, and where
it opens the gripper (the place in the holder). The demonstration is judged twice: by the saved
LeRobot episode's ``success`` column, and by the evaluation's own :class:`TrialJudge` fed every tick
of the recording (completion, oracle phase order, tool held, dirt left), as a policy trial is.

``TRACT_DOCS_SCREENSHOTS=docs/img pytest -m browser tests/app/test_teleop_demo.py -s`` regenerates
the ``docs/img/teleop_*.png`` figures of docs/teleop.md ("Record your first demo").
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from chromium import chromium_context, needs_chromium
from mink.lie import SO3
from PIL import Image
from polling import wait_for
from test_teleop_app import rig  # noqa: F401  (rig: the stack with teleop mounted)

from app.session import State
from tract_core.data.lerobot import LeRobotDataset
from tract_core.eval.judge import TrialJudge, Verdict
from tract_core.sim.expert import run_expert_episode
from tract_core.task_graph import WIPING_GRAPH, Phase
from tract_core.teleop import TELEOP, RecState

LONG = 120_000  # [ms] software WebGL on a busy 2-core machine renders a frame in ~0.1-1 s
SEED = 0  # the panel's default seed: the operator types nothing
COARSE, FINE = 0.02, 0.005  # [m] the two step sizes the operator uses (the panel's 20 mm and 5 mm)
VIEWPORT = (1100, 800)
SHOTS = ("mode", "grasped", "wiping", "placed", "saved")

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,  # ~8 min on a busy 2-core machine (docs/teleop.md, "Record your first demo")
    pytest.mark.timeout(2400),
    needs_chromium,
]


# ---------------------------------------------------------------- the plan
@dataclass(frozen=True)
class Waypoints:
    """The scripted expert's episode reduced to what an operator aims at (TCP attractor positions)."""

    grasp: np.ndarray  # (3,) where the expert closes the gripper
    lift_z: float  # the height it carries the tool at
    wipe_z: float  # the attractor height of its strokes (below the board top: the pad presses)
    columns: np.ndarray  # x of its stroke columns
    y_ends: tuple[float, float]  # the y ends of its strokes (the nearer the holder first)
    place: np.ndarray  # (3,) where it opens the gripper over the holder
    retract_z: float  # high enough above the released tool for the env's "tool returned"


def waypoints(seed: int) -> Waypoints:
    ep = run_expert_episode(seed, render=False)
    assert ep.meta["success"], ep.meta
    a, phase = ep.action, ep.phase
    closed = a[:, 6] > 0.5
    close = int(np.argmax(closed))
    release = close + int(np.argmax(~closed[close:]))
    wipe = a[phase == Phase.P3]
    v = np.diff(wipe[:, :2], axis=0)
    along = np.abs(v[:, 1]) > 3 * np.abs(v[:, 0]) + 1e-4  # ticks of a stroke along a column (y)
    xs = np.sort(wipe[1:][along, 0])
    gaps = np.flatnonzero(np.diff(xs) > 0.02)  # columns: clusters of stroke x more than 2 cm apart
    columns = np.array([np.median(c) for c in np.split(xs, gaps + 1)])
    y0 = float(wipe[0, 1])  # the first stroke starts at the end nearer the holder
    y1 = float(wipe[np.argmax(np.abs(wipe[:, 1] - y0)), 1])
    place = a[release - 1, :3].astype(float)
    return Waypoints(
        grasp=a[close, :3].astype(float),
        lift_z=float(a[phase == Phase.P1, 2].max()),
        wipe_z=float(np.median(wipe[:, 2])),
        columns=columns,
        y_ends=(y0, y1),
        place=place,
        retract_z=float(place[2] + 0.08),
    )


def strokes(w: Waypoints, reach: float = 0.17) -> list[np.ndarray]:
    """The board points to click, in order: up each column and diagonally to the next one's start.

    A stroke along +x or +y reaches past the gizmo's arrow on that axis (0.15 m at scale 0.15: a
    click on a gizmo handle grabs the gizmo instead of reaching the scene), so each column spans at
    least ``reach`` (the expert's span, stretched symmetrically), which stays on the board.
    """
    ya, yb = w.y_ends
    mid, half = 0.5 * (ya + yb), max(0.5 * abs(yb - ya), 0.5 * reach)
    sign = 1.0 if yb > ya else -1.0
    ya, yb = mid - sign * half, mid + sign * half
    pts = []
    for x in w.columns:
        pts += [np.array([x, ya]), np.array([x, yb])]
    return pts


def presses(dz: float, tol: float) -> list[tuple[float, int]]:
    """(step, signed count) to move the target height by ``dz`` within ``tol``: coarse, then fine."""
    out = []
    n = int(np.floor((abs(dz) + tol) / COARSE))
    if n:
        out.append((COARSE, int(np.sign(dz)) * n))
    rest = dz - np.sign(dz) * n * COARSE
    if abs(rest) > tol:
        out.append((FINE, int(np.round(rest / FINE))))
    return out


# ---------------------------------------------------------------- the evaluation's judge, alongside
class JudgeListener:
    """A session listener that feeds every tick of the recorded episode to the evaluation's
    :class:`TrialJudge` (as the session does for a policy run) and keeps the first verdict."""

    def __init__(self) -> None:
        self.judge: TrialJudge | None = None
        self.verdict: Verdict | None = None

    def begin(self, loop, run) -> None:
        if run.variant == TELEOP and loop.recorder.state is RecState.RECORDING:
            self.judge, self.verdict = TrialJudge(tick_hz=loop.env.config.tick_hz), None
            self.judge.start(loop.env.render_board())

    def tick(self, loop, rec) -> None:
        if self.judge is None or self.verdict is not None:
            return
        end = self.judge.update(rec, loop.done, loop.done_reason, loop.info)
        if end is not None:
            self.verdict = self.judge.verdict(end, loop.env.render_board(), loop.env.tool_rest_error())

    def end(self, loop, status) -> None:
        pass


# ---------------------------------------------------------------- the operator in the browser
class Operator:
    """What a person at the viser tab does: clicks, keys, buttons; each one counted."""

    def __init__(self, page, rig, shots: list[Path]) -> None:  # noqa: F811
        self.page, self.rig, self.teleop = page, rig, rig.teleop
        self.shots = shots
        self.actions: Counter[str] = Counter()
        self.step: float | None = None
        self.wall0 = time.monotonic()
        self.view: tuple | None = None  # camera rotation, position, vertical fov, canvas box

    # what the operator does
    def button(self, name: str) -> None:
        self.page.get_by_role("button", name=name, exact=True).click(force=True, timeout=LONG)
        self.actions["button"] += 1

    def select_step(self, step: float) -> None:
        if self.step == step:
            return
        label = f"{step * 1000:g} mm"
        self.page.get_by_role("combobox", name="step").click(force=True, timeout=LONG)
        self.page.get_by_role("option", name=label, exact=True).click(force=True, timeout=LONG)
        self.page.get_by_text("teleop on").first.click(force=True, timeout=LONG)  # out of the field
        self.actions["select"] += 3  # open the list, pick the size, click beside it (keys reach viser)
        wait_for(lambda: self.rig.panel.step.value == label)
        self.step = step

    def key(self, key: str, times: int = 1) -> None:
        """Press ``key`` ``times`` times in a row (as fast as one types), then wait for its effect."""
        st, sim, before = self.status(), self.rig.stack.session.status.state, self._toggles()
        for _ in range(times):
            self.page.keyboard.press(key.lower())
        self.actions["key"] += times
        if key in "UM":
            z = st.target[2] + (1 if key == "U" else -1) * times * self.step
            wait_for(lambda: abs(self.target()[2] - z) < 1e-6, timeout=120.0)
        elif key == "P":
            wait_for(lambda: self.rig.stack.session.status.state != sim, timeout=120.0)
        else:
            wait_for(lambda: self._toggles() != before, timeout=120.0)

    def _toggles(self) -> tuple:
        st = self.status()
        return st.gripper, st.label, st.recording

    def pause(self) -> None:
        """Key P: freeze sim time while aiming (a paused loop neither ticks nor records)."""
        self.key("P")
        assert self.rig.stack.session.status.state is State.PAUSED

    def run(self) -> None:
        self.key("P")
        assert self.rig.stack.session.status.state is State.RUNNING

    def height(self, z: float, tol: float) -> None:
        """U / M presses that bring the target height within ``tol`` of ``z``."""
        for step, n in presses(z - self.target()[2], tol):
            self.select_step(step)
            self.key("U" if n > 0 else "M", abs(n))

    def click(self, xy: np.ndarray) -> np.ndarray:
        """A click on the canvas pixel whose camera ray meets the target's plane at ``xy``."""
        goal = np.r_[xy, self.target()[2]]
        x, y = self.pixel(goal)
        before = self.target()

        def moved() -> bool:
            return bool(np.linalg.norm(self.target()[:2] - before[:2]) > 1e-4)

        self.page.mouse.move(x, y)  # the pointer comes to rest there first, as a hand's does
        for attempt in range(3):  # a starved page may take the press for a drag: click again
            time.sleep(0.5)
            self.page.mouse.click(x, y)
            self.actions["click"] += 1
            deadline = time.monotonic() + 30.0
            while not moved() and time.monotonic() < deadline:
                time.sleep(0.05)
            if moved():
                break
            self.log(f"click {attempt + 1} at ({x:.1f}, {y:.1f}) px reached nothing")
        assert moved(), f"three clicks at ({x:.1f}, {y:.1f}) px did not move the target"
        miss = self.target()[:3] - goal
        self.log(
            f"click at ({x:.1f}, {y:.1f}) px: target {np.round(self.target(), 4)}, "
            f"{1e3 * np.linalg.norm(miss):.1f} mm off"
        )
        return miss

    def shot(self, name: str) -> None:
        """The page as PNG, in 256 colours (a docs figure of ~100-300 kB rather than ~1 MB)."""
        image = Image.open(io.BytesIO(self.page.screenshot(timeout=LONG))).convert("RGB").quantize(256)
        path = self.shots[0] / f"teleop_{name}.png"
        image.save(path, optimize=True)
        for extra in self.shots[1:]:
            shutil.copyfile(path, extra / path.name)
        self.log(f"screenshot {path.name}")

    def log(self, what: str) -> None:
        print(f"  [{time.monotonic() - self.wall0:6.1f} s wall, t = {self.status().tick / 30:5.1f} s] {what}")

    # what the operator sees (and the test reads to wait)
    def status(self):
        return self.teleop.loop.status()

    def target(self) -> np.ndarray:
        return self.status().target[:3]

    def tcp(self) -> np.ndarray:
        env = self.teleop.loop.env
        return env.data.site_xpos[env.ids.tcp_site].copy()

    def wait_sim(self, done, seconds: float, what: str) -> None:
        """Until ``done()``, at most ``seconds`` of sim time (the loop ticks at 30 Hz)."""
        t0 = self.status().tick
        limit = t0 + round(seconds * 30)
        deadline = time.monotonic() + 600.0
        while not done():
            tick = self.status().tick
            assert tick < limit, (
                f"{what}: not within {seconds} s of sim time (TCP at {np.round(self.tcp(), 4)})"
            )
            assert time.monotonic() < deadline, f"{what}: the sim stopped ticking"
            time.sleep(0.02)

    def arrive(
        self, xy_tol: float = 0.004, z_tol: float = 0.006, seconds: float = 6.0, z: bool = True
    ) -> None:
        def there() -> bool:
            d = self.tcp() - self.target()
            return bool(np.linalg.norm(d[:2]) < xy_tol and (not z or abs(d[2]) < z_tol))

        self.wait_sim(there, seconds, f"arrive at {np.round(self.target(), 3)}")
        self.log(f"at {np.round(self.tcp(), 3)} (target {np.round(self.target(), 3)})")

    def pixel(self, p: np.ndarray) -> tuple[float, float]:
        """Page coordinates of the world point ``p`` through the tab's camera (pinhole, OpenCV frame:
        +z looks, +x right, +y down), on the canvas the page lays out."""
        if self.view is None:  # the operator never moves the camera: read it once
            (client,) = self.rig.stack.viser.get_clients().values()
            cam = client.camera
            self.view = (
                SO3(np.asarray(cam.wxyz)).as_matrix(),
                np.asarray(cam.position),
                cam.fov,
                self.canvas(),
            )
        R, position, fov, box = self.view
        pc = R.T @ (np.asarray(p) - position)
        assert pc[2] > 0, "the point is behind the camera"
        f = 0.5 * box["height"] / np.tan(0.5 * fov)
        u = 0.5 * box["width"] + f * pc[0] / pc[2]
        v = 0.5 * box["height"] + f * pc[1] / pc[2]
        assert 0 < u < box["width"] and 0 < v < box["height"], f"{p} is outside the view"
        return box["x"] + u, box["y"] + v

    def canvas(self) -> dict:
        boxes = [b for b in (c.bounding_box() for c in self.page.locator("canvas").all()) if b]
        return max(boxes, key=lambda b: b["width"] * b["height"])  # the 3-D view, not a plot


def test_one_demonstration_in_the_browser_succeeds_and_is_saved(rig, tmp_path):  # noqa: F811
    sync_api = pytest.importorskip("playwright.sync_api")
    w = waypoints(SEED)
    teleop = rig.teleop
    judge = JudgeListener()
    rig.stack.session.add_listener(judge)
    shots = [tmp_path]
    if os.environ.get("TRACT_DOCS_SCREENSHOTS"):
        shots.append(Path(os.environ["TRACT_DOCS_SCREENSHOTS"]))
        shots[-1].mkdir(parents=True, exist_ok=True)
    wall0 = time.monotonic()
    with sync_api.sync_playwright() as pw, chromium_context(pw, VIEWPORT) as (browser, guard):
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{rig.viser_port}", timeout=LONG)
        page.get_by_role("tab", name="Teleop").click(timeout=LONG)
        page.get_by_role("button", name="Teleop mode").wait_for(timeout=LONG)
        wait_for(lambda: len(rig.stack.viser.get_clients()) == 1)
        op = Operator(page, rig, shots)
        with contextlib.suppress(sync_api.TimeoutError):  # viser's "software WebGL" notice: not the demo
            page.locator(".mantine-Notification-closeButton").first.click(force=True, timeout=30_000)
        op.button("Teleop mode")
        wait_for(lambda: teleop.active and op.status().tick > 5)
        op.shot("mode")
        op.select_step(COARSE)
        op.button("Record")
        wait_for(lambda: op.status().recording is RecState.RECORDING)
        # Sim time (and the recording) runs from Record. The operator aims paused and runs to move,
        # pausing as soon as the arm is there: the judge's stall rule fails 5 s without progress.
        op.pause()
        # P0: over the tool, down to the handle
        op.click(w.grasp[:2])
        op.run()
        op.arrive(seconds=8.0)
        op.pause()
        op.height(w.grasp[2], tol=0.003)
        op.run()
        op.arrive()
        op.pause()
        # P1: grasp and lift (a label needs a recorded frame of the one before: P0 has many)
        op.key("G")
        op.run()
        op.wait_sim(lambda: teleop.loop.info.get("grasped", False), 2.0, "grasp")
        op.pause()
        op.key("N")  # P1
        op.height(w.lift_z, tol=0.01)
        op.run()
        op.arrive()
        op.pause()
        op.key("N")  # P2
        op.shot("grasped")
        # P2: over the first column's start, down onto the board
        points = strokes(w)
        op.click(points[0])
        op.run()
        op.arrive()
        op.pause()
        op.height(w.wipe_z, tol=0.006)
        op.run()
        op.wait_sim(lambda: teleop.loop.info.get("oracle_phase") == Phase.P3, 6.0, "contact")
        op.pause()
        op.key("N")  # P3
        for k, xy in enumerate(points[1:]):  # each stroke: aim paused, run until the pad is there
            op.click(xy)
            op.run()
            op.arrive(xy_tol=0.012, seconds=8.0, z=False)
            op.pause()
            if k == 2:
                op.shot("wiping")
        # P4: lift off; P5: over the holder, down, release, retract
        op.height(w.lift_z, tol=0.01)
        op.run()
        op.wait_sim(lambda: teleop.loop.info.get("oracle_phase") == Phase.P4, 4.0, "lift off")
        op.arrive()
        op.pause()
        op.key("N")  # P4
        op.click(w.place[:2])
        op.run()
        op.arrive()
        op.pause()
        op.key("N")  # P5
        op.height(w.place[2], tol=0.003)
        op.run()
        op.arrive()
        op.pause()
        op.key("G")  # open
        op.select_step(COARSE)
        op.run()
        op.wait_sim(lambda: not teleop.loop.info.get("grasped", True), 2.0, "release")
        op.pause()  # the fingers open meanwhile; keys are slowest while the page draws a moving arm
        op.height(w.retract_z, tol=0.01)
        op.run()
        op.wait_sim(lambda: judge.verdict is not None, 6.0, "the judge's verdict")
        op.key("X")
        op.shot("placed")
        op.button("Save")
        wait_for(lambda: op.status().recording is RecState.IDLE)
        page.get_by_text("saved episode 0").wait_for(timeout=LONG)
        op.shot("saved")
        guard.check()
    wall = time.monotonic() - wall0
    verdict = judge.verdict
    ds = LeRobotDataset(teleop.dataset_path("teleop"))
    (row,) = ds.episodes.to_dicts()
    phases = ds.episode(0).phase.tolist()
    n = sum(op.actions.values())
    print(
        f"\ndemonstration: {n} operator actions ({dict(op.actions)}), {row['length'] / 30.0:.1f} s of sim "
        f"time recorded ({row['length']} frames), judge: {verdict.summary()}, "
        f"saved success {row['success']}, wipe completion {row['wipe_completion']:.1f}%, "
        f"wall {wall:.0f} s"
    )
    assert verdict.success, verdict.summary()  # the evaluation's full-sequence success
    assert row["success"] and row["source"] == "teleop" and row["seed"] == SEED
    assert WIPING_GRAPH.is_legal_sequence(phases) and row["phase_sequence"] == [0, 1, 2, 3, 4, 5]
    for name in SHOTS:
        assert (tmp_path / f"teleop_{name}.png").stat().st_size > 10_000
