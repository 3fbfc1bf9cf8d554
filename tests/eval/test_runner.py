"""The trial runner: where a worker writes its files, what Ctrl-C leaves behind, and --resume after it."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from dataclasses import replace

import polars as pl
import pytest
from eval_standins import random_checkpoints

from tract_core.backend import Shipped
from tract_core.cli import main
from tract_core.eval.protocol import EvalConfig, TrialSpec
from tract_core.eval.runner import MARKER, TrialWorker


@pytest.mark.slow
def test_a_worker_that_sees_no_driver_storage_loads_shipped_checkpoints_and_returns_its_files(tmp_path):
    root = random_checkpoints(tmp_path / "ckpt")
    elsewhere = replace(Shipped.of(root), path=tmp_path / "driver")  # a path this worker does not have
    out = tmp_path / "out"
    out.mkdir()
    spec, config = TrialSpec("TF", "nominal", 3), EvalConfig(time_limit_s=1.0)
    worker = TrialWorker(config, elsewhere, out, token="driver's")  # and no marker in out: not shared
    try:
        result = worker.run(spec)
    finally:
        worker.close()
    row = result.row
    assert list(out.iterdir()) == []
    assert set(result.files) == {row["recording"], row["board_start"], row["board_end"]}
    assert row["checkpoint"] == str(tmp_path / "driver" / "tract")  # the driver's path, not the copy

    (out / MARKER).write_text("driver's")  # the driver's marker: the worker shares its storage
    worker = TrialWorker(config, Shipped.of(root), out, token="driver's")
    try:
        shared = worker.run(spec)
    finally:
        worker.close()
    assert shared.files == {} and (out / shared.row["recording"]).is_file()
    assert shared.row["checkpoint"] == str(root / "tract")


@pytest.mark.slow
def test_ctrl_c_writes_the_finished_trials_drops_the_cut_off_one_and_resume_runs_the_rest(tmp_path):
    root = random_checkpoints(tmp_path / "ckpt")
    out = tmp_path / "out"
    args = ["eval", "--variants", "TF", "--trials", "3", "--time-limit", "2", "--checkpoints", str(root)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "tract_core.cli", *args, "--out", str(out), "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    second = out / "recordings" / "TF_nominal_1001.rrd"  # opened as the second trial starts
    deadline = time.monotonic() + 600
    while not second.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 130, stderr
    assert "interrupted: wrote the outputs of the" in stdout
    trials = pl.read_parquet(out / "trials.parquet")
    assert trials["trial_id"].to_list() == ["TF_nominal_1000"] and (out / "table.md").is_file()
    named = set(trials.select("recording", "board_start", "board_end").unpivot()["value"])
    written = {str(p.relative_to(out)) for d in ("recordings", "boards") for p in (out / d).iterdir()}
    assert written == named

    assert main([*args, "--out", str(out), "--no-progress", "--resume"]) == 0  # the same command goes on
    resumed = pl.read_parquet(out / "trials.parquet")
    assert resumed["trial_id"].to_list() == ["TF_nominal_1000", "TF_nominal_1001", "TF_nominal_1002"]
    assert resumed.head(1).equals(trials)
