"""One closed-loop trial: run the control loop to its end, record it, and score it.

A trial ends at the first of: the environment reports the tool returned (``completed``), the stall
criterion fires (``stall``), the loop stops on the time limit (``time_limit``, the env's truncation)
or on divergence (``diverged``). Scores are computed afterwards from the TickRecords:
full-sequence success (:mod:`tract_core.eval.sequence`), wipe completion from the start and end
top-down board images (:func:`tract_core.wipe_metric.wipe_completion`), stall, and the automated
reviewer's phase-ambiguity verdict with its rule hits (:mod:`tract_core.eval.reviewer`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2

from tract_core.eval.judge import TrialJudge
from tract_core.eval.protocol import EvalConfig, TrialSpec
from tract_core.eval.reviewer import review
from tract_core.eval.sequence import COMPLETED
from tract_core.eval.trajectory import first_wipe_dirt
from tract_core.rerun_log import RecorderConfig, RunRecorder
from tract_core.runtime import ControlLoop

RECORDINGS = "recordings"
BOARDS = "boards"


def run_trial(
    loop: ControlLoop, spec: TrialSpec, config: EvalConfig, out_dir: Path, checkpoint: str = ""
) -> dict:
    """Run ``spec`` on ``loop`` (whose variant must be ``spec.variant``); returns its trials.parquet row."""
    if loop.variant.name != spec.variant:
        raise ValueError(f"loop runs {loop.variant.name}, trial asks for {spec.variant}")
    wall0 = time.perf_counter()
    env = loop.env
    loop.reset(seed=spec.seed, friction=spec.friction, scene=spec.scene)
    friction, scene = dict(loop.info["friction"]), loop.info["scene"]  # as the env drew them
    start_board = env.render_board()
    rrd = Path(RECORDINGS) / f"{spec.trial_id}.rrd"
    recorder = None
    if config.record:
        cams = tuple(loop.obs["pixels"])
        recorder = RunRecorder(out_dir / rrd, RecorderConfig(cameras=cams, horizon=loop.policy.horizon))
    judge = TrialJudge(config.stall, config.success, tick_hz=env.config.tick_hz)
    judge.start(start_board)
    end_reason, end_board = None, start_board
    try:
        while end_reason is None:
            rec = loop.tick()
            end_reason = judge.update(rec, loop.done, loop.done_reason, loop.info)
            board = None
            if end_reason is not None:
                board = end_board = env.render_board()
            elif recorder is not None and recorder.board_due(rec.tick):
                board = env.render_board()
            if recorder is not None:
                recorder.log(rec, board=board)
        if recorder is not None:
            recorder.event(f"trial ended: {end_reason}", level="INFO" if end_reason == COMPLETED else "WARN")
    finally:
        if recorder is not None:
            recorder.close()

    traj = judge.trajectory
    verdict = judge.verdict(end_reason, end_board, env.tool_rest_error())
    stall_at = verdict.stall
    rv = review(traj, config.success.max_dirt, config.review)
    boards = {}
    for name, img in (("start", start_board), ("end", end_board)):
        rel = Path(BOARDS) / f"{spec.trial_id}_{name}.png"
        (out_dir / rel).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(out_dir / rel), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        boards[name] = str(rel)
    return {
        "trial_id": spec.trial_id,
        "variant": spec.variant,
        "friction": spec.friction,
        "scene": scene,
        "seed": spec.seed,
        "success": verdict.success,
        "wipe_completion": verdict.wipe_completion,
        "ambiguity": rv.verdict,
        "stall": end_reason == "stall",
        "end_reason": end_reason,
        "failure_reason": verdict.failure,
        "duration_s": verdict.duration_s,
        "ticks": verdict.ticks,
        "wall_s": time.perf_counter() - wall0,
        "phase_sequence": list(verdict.phases),
        "reworks": verdict.reworks,
        "final_dirt": verdict.dirt_remaining,
        "first_wipe_dirt": first_wipe_dirt(traj),
        "state_wipe_completion": float(100.0 * (1.0 - traj.dirt[-1])),
        "tool_xy_error_mm": verdict.tool_xy_error_mm,  # final tool pose against its holder pose (privileged)
        "tool_z_error_mm": verdict.tool_z_error_mm,
        "stall_start_s": None
        if stall_at is None
        else float(traj.time_s[traj.tick == stall_at.start_tick][0]),
        "stall_detail": None if stall_at is None else stall_at.detail,
        "rule_hits": [h.to_dict() for h in rv.hits],
        "pending_checks": list(rv.pending),
        "ambiguity_source": "reviewer",
        "recording": str(rrd) if recorder is not None else None,
        "board_start": boards["start"],
        "board_end": boards["end"],
        "friction_draw": json.dumps(friction),
        "checkpoint": checkpoint,
    }
