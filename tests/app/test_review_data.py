"""Review test data: real .rrd files from synthetic TickRecords, a trials.parquet, and the review app.

The other review tests import the builders below. The tests here check that what the review
serves is what was recorded: the frame at a tick is that tick's image, and a view logged every
15 ticks answers with the latest image at or before the tick asked for.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import cv2
import numpy as np
import uvicorn
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.rerun_viewer import RerunViewer, free_port
from app.review import review_router
from tract_core.eval.outputs import TRIALS, trials_frame
from tract_core.eval.protocol import TrialSpec
from tract_core.rerun_log import RecorderConfig, RunRecorder
from tract_core.telemetry import TickRecord

H = 30
TICKS = 45
EVAL_VARIANTS = ("A0", "TP", "TF")
SEEDS = (0, 1)
DASHBOARD_FILE = "20260101-120000_TR_7.rrd"
VARIANT_NAMES = ("A0", "A1", "TP", "TU", "TR", "TF")


def brightness(tick: int) -> int:
    """Every tick's camera image is one flat grey level, so a served frame names its tick."""
    return (40 + 4 * tick) % 256


def tick_records(variant: str, n: int = TICKS) -> list[TickRecord]:
    """A run whose telemetry is what the variant would log: A0 has no phase, γ or s_t."""
    phased, routed = variant != "A0", variant in ("TP", "TR", "TF")
    out = []
    for t in range(n):
        accepted = min(t // 15, 5)
        k = H - t % H
        out.append(
            TickRecord(
                tick=t,
                time_s=t / 30,
                episode=0,
                variant=variant,
                transition_seq=accepted,
                raw_phase=min((t + 4) // 15, 5) if phased else None,
                accepted_phase=accepted if phased else None,
                transition=phased and t > 0 and t % 15 == 0,
                gamma=(np.arange(H) >= k).astype(float) if routed else None,
                k_t=k if routed else None,
                s=float(np.sin(t / 7) ** 2) if variant in ("TF", "TP") else None,
                command=np.zeros(7),
                ee_pose=np.array([0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0]),
                oracle_phase=accepted,
                dirt_remaining=1.0 - t / n,
                images={
                    "external": np.full((24, 32, 3), brightness(t), np.uint8),
                    "wrist": np.full((24, 32, 3), 255 - brightness(t), np.uint8),
                },
            )
        )
    return out


def write_recording(path, variant: str, friction: str | None = None, n: int = TICKS) -> None:
    with RunRecorder(path, RecorderConfig(horizon=H)) as rec:
        for r in tick_records(variant, n):
            board = np.full((32, 32, 3), brightness(r.tick), np.uint8) if rec.board_due(r.tick) else None
            rec.log(r, board=board)
            if r.tick == 0 and friction is not None:  # the dashboard's start event
                rec.event(f"start {variant} seed=7 friction={friction}")


def automated_row(spec: TrialSpec) -> dict:
    """A trials.parquet row as `tract eval` writes it, with made-up but consistent verdicts."""
    hit = {"rule": "premature_advance", "start_tick": 15, "end_tick": 20, "start_s": 0.5, "end_s": 0.67}
    ambiguous = spec.variant == "TP" and spec.seed == 0
    return {
        "trial_id": spec.trial_id,
        "variant": spec.variant,
        "friction": spec.friction,
        "seed": spec.seed,
        "success": spec.variant == "TF",
        "wipe_completion": 90.0 if spec.variant == "TF" else 40.0 + spec.seed,
        "ambiguity": None if spec.variant == "A0" else ambiguous,
        "stall": spec.variant == "A0",
        "end_reason": "completed" if spec.variant == "TF" else "stall",
        "duration_s": TICKS / 30,
        "ticks": TICKS,
        "rule_hits": [hit | {"detail": "P3 -> P4 early"}] if ambiguous else [],
        "ambiguity_source": "reviewer",
        "recording": f"recordings/{spec.trial_id}.rrd",
    }


def make_eval_run(out_dir, variants=EVAL_VARIANTS, seeds=SEEDS, friction: str = "nominal"):
    """A `tract eval` output directory: trials.parquet and one .rrd per trial."""
    specs = [TrialSpec(v, friction, s) for s in seeds for v in variants]
    for spec in specs:
        write_recording(out_dir / "recordings" / f"{spec.trial_id}.rrd", spec.variant)
    trials_frame([automated_row(s) for s in specs]).write_parquet(out_dir / TRIALS)
    return out_dir


def make_review_dirs(root):
    """results/ with one eval run, recordings/ with one dashboard run; returns (results, recordings)."""
    results, recordings = root / "results", root / "recordings"
    make_eval_run(results / "table1")
    write_recording(recordings / DASHBOARD_FILE, "TR", friction="perturbed")
    return results, recordings


def review_app(
    results, recordings, db=None, blinded: bool = True, viewer: RerunViewer | None = None
) -> FastAPI:
    app = FastAPI()
    app.include_router(review_router(results, recordings, db, blinded=blinded, viewer=viewer))
    return app


@contextlib.contextmanager
def serve(app: FastAPI, port: int | None = None) -> Iterator[str]:
    """``app`` on a real uvicorn server on loopback (a free port by default); yields its base URL."""
    port = port or free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        while not server.started:
            if not thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            thread.join(0.02)
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(10)


def mean_grey(jpeg: bytes) -> float:
    return float(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_GRAYSCALE).mean())


def test_frames_are_the_recorded_images(tmp_path):
    results, recordings = make_review_dirs(tmp_path)
    client = TestClient(review_app(results, recordings))
    trials = client.get("/api/review/trials", params={"reviewer": "ana"}).json()
    assert len(trials) == len(EVAL_VARIANTS) * len(SEEDS) + 1
    tid = trials[0]["id"]
    detail = client.get(f"/api/review/trials/{tid}").json()
    assert detail["ticks"] == list(range(TICKS))
    np.testing.assert_allclose(detail["times"], np.arange(TICKS) / 30, atol=1e-4)
    views = {v["name"]: v["ticks"] for v in detail["views"]}
    assert views == {"external": list(range(TICKS)), "wrist": list(range(TICKS)), "board": [0, 15, 30]}

    def grey(view: str, tick: int) -> float:
        r = client.get(f"/api/review/trials/{tid}/frames/{view}", params={"tick": tick})
        assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
        return mean_grey(r.content)

    for tick in (0, 17, TICKS - 1):
        assert abs(grey("external", tick) - brightness(tick)) < 2
        assert abs(grey("wrist", tick) - (255 - brightness(tick))) < 2
    assert abs(grey("board", 29) - brightness(15)) < 2  # the latest board image at or before tick 29
    assert abs(grey("board", 10_000) - brightness(30)) < 2
