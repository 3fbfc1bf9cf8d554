import json

import numpy as np
import pytest
from eval_standins import random_checkpoints

from tract_core.cli import main
from tract_core.eval.reach import follows


def test_a_hand_that_follows_the_tool_has_slope_one_and_a_fixed_hand_slope_zero():
    tool = np.array([[0.40, -0.30], [0.41, -0.29], [0.39, -0.32], [0.42, -0.31]])
    tracking = follows(tool + np.array([0.001, -0.002]), tool)
    assert tracking["x"]["slope"] == pytest.approx(1.0) and tracking["y"]["corr"] == pytest.approx(1.0)
    assert tracking["x"]["offset_mm"] == [1.0, 1.0, 1.0] and tracking["y"]["offset_mm"] == [-2.0, -2.0, -2.0]
    fixed = follows(np.tile([0.395, -0.315], (4, 1)), tool)
    assert fixed["x"]["slope"] == pytest.approx(0.0, abs=1e-9) and fixed["y"]["hand_sd_mm"] == 0.0
    assert fixed["x"]["corr"] is None  # undefined, and not a NaN in the JSON
    assert fixed["y"]["tool_sd_mm"] == pytest.approx(1000 * tool[:, 1].std(), abs=0.05)


def test_bench_reach_runs_a_checkpoint_and_the_expert_on_the_same_seeds(tmp_path, capsys):
    """An untrained checkpoint in the randomised scene: the expert, the reference, follows the tool."""
    root = random_checkpoints(tmp_path / "ckpt")
    args = ["bench", "reach", "--variant", "TF", "--checkpoints", str(root), "--seed", "1000", "--seeds", "3"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["seeds"] == [1000, 1002] and out["scene"] == "randomized" and len(out["trials"]) == 3
    assert len({tuple(t["tool"]) for t in out["trials"]}) == 3  # the holder moved per seed
    for axis in "xy":
        assert out["expert"][axis]["slope"] == pytest.approx(1.0, abs=0.15)
        assert abs(out["expert"][axis]["offset_mm"][0]) < 5.0


def test_bench_reach_refuses_a_root_without_the_checkpoint(tmp_path, capsys):
    assert main(["bench", "reach", "--checkpoints", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing checkpoints" in err
