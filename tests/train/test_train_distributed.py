import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import read_metrics, run_cli, train_argv
from safetensors.numpy import load_file


@pytest.mark.slow
def test_torchrun_two_gloo_processes_train_like_one(tiny_dataset, tiny_configs, tmp_path):
    argv = train_argv(tiny_dataset, "tract", tmp_path / "ddp", tiny_configs)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    proc = subprocess.run(
        [*cmd, "-m", "tract_core.cli", *argv], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert run_cli(train_argv(tiny_dataset, "tract", tmp_path / "one", tiny_configs)) == 0

    ddp, one = tmp_path / "ddp", tmp_path / "one"
    extra = json.loads((ddp / "config.json").read_text())["extra"]
    assert {s["world"] for s in extra["training"]["stages"].values()} == {2}
    assert (ddp / "command.txt").read_text().startswith("torchrun --nproc_per_node 2 -m tract_core.cli train")
    # step 1 starts from the same weights: the two shards together are exactly the global batch
    first = [next(r for r in read_metrics(d) if r["split"] == "train") for d in (ddp, one)]
    for term in ("action", "grip", "sb", "route", "alias", "total"):
        assert first[0][term] == pytest.approx(first[1][term], rel=1e-4, abs=1e-6)
    # replicas stayed identical (check_replicas raises otherwise) and track the one-process run up to
    # float reordering amplified by Adam
    a, b = load_file(str(ddp / "model.safetensors")), load_file(str(one / "model.safetensors"))
    worst = max(float(np.abs(a[k] - b[k]).max()) for k in a)
    assert worst < 0.1
    assert [(r["stage"], r["step"]) for r in read_metrics(ddp)] == [
        (r["stage"], r["step"]) for r in read_metrics(one)
    ]
