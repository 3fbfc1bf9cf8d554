"""`tract bench policy` runs end to end and reports every arch (slow: full-size models), and its
view-subset baseline."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch

from tract_core.cli import main
from tract_core.errors import UsageError
from tract_core.eval.checkpoints import checkpoint_dir, default_checkpoint_root, load_policy
from tract_core.policy.bench import bench_policy, view_subset
from tract_core.policy.checkpoint import load_checkpoint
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


def test_view_subset_keeps_the_kept_views_weights_and_loads_as_a_checkpoint(tmp_path) -> None:
    """The 2-view baseline of ``--baseline-views``: the shipped tract with the overhead view dropped
    (its view embedding removed, every other tensor equal) loads through load_policy and ticks."""
    src = checkpoint_dir(default_checkpoint_root(), "TF")
    dst = view_subset(src, tmp_path / "tract", ("external", "wrist"))
    full, _, _ = load_checkpoint(src)
    loaded = load_policy(dst, device="cpu")
    assert loaded.cameras == ("external", "wrist")
    a, b = full.state_dict(), loaded.policy.model.state_dict()
    assert set(a) == set(b)
    assert torch.equal(b["encoder.view_emb"], a["encoder.view_emb"][[0, 1]])
    assert all(torch.equal(a[k], b[k]) for k in a if k != "encoder.view_emb")
    s = loaded.image_size
    obs = {
        "pixels": {c: np.zeros((s, s, 3), np.uint8) for c in loaded.cameras},
        "agent_pos": np.zeros(13, np.float32),
    }
    loaded.policy.reset()
    loaded.policy.observe(obs, np.zeros((10, 7)), 0)
    chunk = loaded.policy.generate(0)
    assert chunk.actions.shape == (loaded.policy.horizon, 7) and np.isfinite(chunk.actions).all()


def test_baseline_views_bad_input_is_a_one_line_error(tmp_path, capsys) -> None:
    src = checkpoint_dir(default_checkpoint_root(), "TF")
    with pytest.raises(UsageError, match="must name some of"):
        view_subset(src, tmp_path / "x", ("external", "ceiling"))
    assert not (tmp_path / "x").exists()
    assert main(["bench", "policy", "--baseline", str(tmp_path), "--baseline-views", "wrist"]) != 0
    assert "not both" in capsys.readouterr().err
    assert main(["bench", "policy", "--baseline-views", "ceiling"]) != 0  # fails before any timing
    err = capsys.readouterr().err.strip()
    assert "must name some of" in err and len(err.splitlines()) == 1
