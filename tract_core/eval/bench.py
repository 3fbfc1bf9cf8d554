"""`tract bench eval`: closed-loop evaluation throughput, in trials per hour.

Runs ``--repeats`` trials of each of the six variants with two worker processes (the target
machine's two cores), recordings and scoring included, exactly as `tract eval` does, and reports
the median trial wall time and trials per hour = workers x 3600 / median. The target is six variants
x 10 trials in 30 minutes or less.

With the shipped checkpoints the trials follow the protocol. Without them, untrained checkpoints of
the four architectures stand in and the stall criterion is switched off, so every trial runs to
the time limit: the worst case a trial can cost, hence a lower bound on the throughput.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch

from tract_core.backend import LocalBackend
from tract_core.eval.checkpoints import default_checkpoint_root
from tract_core.eval.protocol import EvalConfig, trial_specs
from tract_core.eval.runner import run_trials
from tract_core.policy.checkpoint import save_checkpoint
from tract_core.policy.config import ARCHS, PolicyConfig
from tract_core.policy.model import build_model
from tract_core.runtime import VARIANTS
from tract_core.world import declaration

WORKERS = 2
TARGET_MINUTES = 30.0
TARGET_TRIALS = 6 * 10

# The workspace's scale: TCP around (0.5, 0, 0.2) m, ±0.1-0.15 m; forces of a few newtons.
UNTRAINED_NORM = {
    "state": {
        "mean": [0.5, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.04],
        "std": [0.1, 0.15, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 5.0, 5.0, 5.0, 0.02],
    },
    "action": {"mean": [0.5, 0.0, 0.2, 0.0, 0.0, 0.0, 0.5], "std": [0.1, 0.15, 0.1, 0.1, 0.1, 0.1, 0.5]},
}


def untrained_checkpoints(
    root: Path, archs: tuple[str, ...] = ARCHS, image_size: int = 64, seed: int = 0
) -> Path:
    """``root/<arch>/`` checkpoints of new models (fixed seed), laid out as `tract train` does; they
    declare this world, with no scene seen."""
    for arch in archs:
        torch.manual_seed(seed)
        cfg = PolicyConfig(arch=arch, image_size=image_size, norm=UNTRAINED_NORM)
        extra = {"untrained": True, "world": declaration((), cfg.cameras)}
        save_checkpoint(Path(root) / arch, build_model(cfg), cfg, extra=extra)
    return Path(root)


def bench_eval(args: argparse.Namespace) -> dict:
    shipped = default_checkpoint_root()
    have_shipped = all((shipped / a).is_dir() for a in ARCHS)
    config = EvalConfig()
    specs = trial_specs(list(VARIANTS), [args.friction], args.repeats, args.seed)
    with tempfile.TemporaryDirectory(prefix="tract-bench-eval-") as tmp:
        root = (
            shipped if have_shipped else untrained_checkpoints(Path(tmp) / "ckpt", image_size=args.image_size)
        )
        if not have_shipped:
            config = replace(config, stall=replace(config.stall, window_s=config.time_limit_s + 1.0))
        out = Path(tmp) / "out"
        out.mkdir()
        t0 = time.perf_counter()
        rows = run_trials(specs, config, root, out, LocalBackend(WORKERS), progress=False)
        elapsed = time.perf_counter() - t0
    wall = [r["wall_s"] for r in rows]
    sim = [r["duration_s"] for r in rows]
    median_wall = statistics.median(wall)
    per_hour = WORKERS * 3600.0 / median_wall
    return {
        "checkpoints": str(shipped)
        if have_shipped
        else "untrained stand-ins, stall criterion off (worst case)",
        "trials": len(rows),
        "workers": WORKERS,
        "friction": args.friction,
        "median_trial_wall_s": round(median_wall, 2),
        "median_trial_sim_s": round(statistics.median(sim), 2),
        "wall_per_sim_second": round(sum(wall) / sum(sim), 3),
        "trials_per_hour": round(per_hour, 1),
        "elapsed_s": round(elapsed, 1),
        "trials_per_hour_elapsed": round(len(rows) * 3600.0 / elapsed, 1),
        "projected_minutes_6x10": round(60.0 * TARGET_TRIALS / per_hour, 1),
        "target_minutes_6x10": TARGET_MINUTES,
        "meets_target": 60.0 * TARGET_TRIALS / per_hour <= TARGET_MINUTES,
        "median_wall_s_by_variant": {
            v: round(statistics.median(r["wall_s"] for r in rows if r["variant"] == v), 2) for v in VARIANTS
        },
        "end_reasons": {
            k: sum(r["end_reason"] == k for r in rows) for k in sorted({r["end_reason"] for r in rows})
        },
    }
