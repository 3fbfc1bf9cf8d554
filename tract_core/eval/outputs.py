"""What `tract eval` leaves in its output directory, besides the per-trial recordings and boards.

- ``trials.parquet``: one row per trial (:data:`TRIAL_SCHEMA`);
- ``table.md``: Table I with Wilson intervals (:mod:`tract_core.eval.table`);
- ``summary.parquet``: the same table as numbers;
- ``wiping.png``: the wiping figure (:mod:`tract_core.eval.figure`);
- ``protocol.json``: the benchmark and its protocol revision, the command line, every criterion
  the trials were held to and the environment they ran in (:func:`environment`).

The tables and ``protocol.json`` are written to a temporary file and renamed into place, so that a
reader (the dashboard polls ``results/``) sees the old file or the new one, never half of one.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import polars as pl

from tract_core.eval.figure import wiping_figure
from tract_core.eval.protocol import EvalConfig
from tract_core.eval.table import format_table, summarise
from tract_core.world import BENCHMARK, PROTOCOL_REVISION

RULE_HIT = pl.Struct(
    {
        "rule": pl.String,
        "start_tick": pl.Int64,
        "end_tick": pl.Int64,
        "start_s": pl.Float64,
        "end_s": pl.Float64,
        "detail": pl.String,
    }
)
TRIAL_SCHEMA: dict[str, pl.DataType] = {
    "trial_id": pl.String,
    "variant": pl.String,
    "friction": pl.String,
    "scene": pl.String,  # fixed or randomized holder pose
    "seed": pl.Int64,
    "success": pl.Boolean,
    "wipe_completion": pl.Float64,  # % from the start/end board images; null if undefined
    "ambiguity": pl.Boolean,  # null: unassigned
    "stall": pl.Boolean,
    "end_reason": pl.String,  # completed / stall / time_limit / diverged / terminated
    "failure_reason": pl.String,  # null on success
    "duration_s": pl.Float64,  # simulated
    "ticks": pl.Int64,
    "wall_s": pl.Float64,
    "phase_sequence": pl.List(pl.Int64),  # oracle phases, run-length encoded
    "reworks": pl.Int64,
    "final_dirt": pl.Float64,
    "first_wipe_dirt": pl.Float64,  # dirt left when the first P3 run ends (before re-wipes); null if none
    "state_wipe_completion": pl.Float64,  # % from the simulator's dirt mask, for cross-checking
    "tool_xy_error_mm": pl.Float64,  # final tool position against its holder pose, horizontal
    "tool_z_error_mm": pl.Float64,  # and vertical (a tool perched on the holder wall is ~ +10 mm)
    "stall_start_s": pl.Float64,
    "stall_detail": pl.String,
    "rule_hits": pl.List(RULE_HIT),
    "pending_checks": pl.List(pl.String),
    "ambiguity_source": pl.String,
    "recording": pl.String,  # relative to the output directory
    "board_start": pl.String,
    "board_end": pl.String,
    "friction_draw": pl.String,  # JSON
    "checkpoint": pl.String,
}
TRIALS = "trials.parquet"
PROTOCOL = "protocol.json"
LIBRARIES = ("mujoco", "torch", "numpy", "opencv-python-headless")  # what a trial's arithmetic runs through


def _cpu() -> str:
    cpuinfo = Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.is_file() else []
    return next(
        (line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), platform.machine()
    )


def environment() -> dict:
    """What a trial depends on besides the code and the checkpoints: library versions, torch's CPU
    kernels (``kernels``: the vector ISA its ops dispatch to), the CPU and the renderer.

    A trial is deterministic on one install, but its arithmetic is not the same across them: forcing
    AVX2 kernels on an AVX-512 host moves a trial's end by a few ticks (docs/evaluation.md,
    "Reproducing a table"), so the table says what it ran on.
    """
    import torch  # here, not at the top: the review catalog and the CLI's light paths import this module

    return {
        "versions": {"python": platform.python_version()}
        | {name: importlib.metadata.version(name) for name in LIBRARIES},
        "kernels": torch.backends.cpu.get_cpu_capability(),
        "cpu": _cpu(),
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
    }


def trials_frame(rows: list[dict]) -> pl.DataFrame:
    return pl.DataFrame(rows, schema=TRIAL_SCHEMA)


def write_atomically(path: Path, write: Callable[[Path], object]) -> Path:
    """``write(tmp)`` into a temporary file beside ``path``, then rename it onto ``path``."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")  # matches neither *.json nor *.parquet
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_tables(trials: pl.DataFrame, out_dir: Path) -> dict[str, Path]:
    """table.md, summary.parquet and wiping.png from a trials table (any verdict source)."""
    out_dir = Path(out_dir)
    summary = summarise(trials)
    paths = {
        "table": out_dir / "table.md",
        "summary": out_dir / "summary.parquet",
        "figure": out_dir / "wiping.png",
    }
    write_atomically(paths["table"], lambda tmp: tmp.write_text(format_table(summary)))
    write_atomically(paths["summary"], summary.write_parquet)
    wiping_figure(trials, out_dir, paths["figure"])
    return paths


def write_outputs(rows: list[dict], out_dir: Path, config: EvalConfig, command: str) -> dict[str, Path]:
    """Everything `tract eval` writes once the trials have run."""
    out_dir = Path(out_dir)
    trials = trials_frame(rows)
    write_atomically(out_dir / TRIALS, trials.write_parquet)
    protocol = json.dumps(
        {
            "benchmark": BENCHMARK,
            "revision": PROTOCOL_REVISION,
            "command": command,
            "config": asdict(config),
            "environment": environment(),
        },
        indent=2,
    )
    write_atomically(out_dir / PROTOCOL, lambda tmp: tmp.write_text(protocol))
    return {"trials": out_dir / TRIALS, **write_tables(trials, out_dir)}
