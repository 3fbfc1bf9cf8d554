"""`tract bench policy` runs end to end and reports every arch (slow: full-size models)."""

from __future__ import annotations

import argparse

import pytest

from tract_core.eval.checkpoints import default_checkpoint_root
from tract_core.policy.bench import bench_policy
from tract_core.policy.config import ARCHS
from tract_core.policy.losses import ARCH_STAGES


@pytest.mark.slow
def test_bench_policy_reports_latency_throughput_and_sizes() -> None:
    shipped = default_checkpoint_root()
    out = bench_policy(argparse.Namespace(repeats=1, seed=0, image_size=64, baseline=shipped))
    assert set(out["archs"]) == set(ARCHS)
    for arch, row in out["archs"].items():
        for key in ("tick_wall_ms", "tick_cpu_ms"):
            assert 0 < row[key]["p50"] <= row[key]["p99"]
        assert set(row["train_samples_per_s"]) == set(ARCH_STAGES[arch])
        assert all(v > 0 for v in row["train_samples_per_s"].values())
        assert (row["parameters"]["manager"] > 0) == (arch != "act")
    for name in ("control_tick_TF_ms", "control_tick_TF_ms_baseline"):  # side by side, alternating
        tick = out[name]
        assert tick["checkpoints"] == str(shipped) and tick["ticks"] > 0
        for key in ("in_loop", "replayed"):  # the replay itself checks its commands equal the sim's
            assert 0 < tick[key]["p50"] <= tick[key]["p99"]
