"""`tract eval` end to end: real env, control loop, checkpoints (untrained here), recordings and outputs."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import polars as pl
import pytest
import torch
from eval_standins import random_checkpoints

from tract_core.cli import main
from tract_core.eval.checkpoints import default_checkpoint_root
from tract_core.eval.outputs import TRIAL_SCHEMA
from tract_core.rerun_log import read_series
from tract_core.world import BENCHMARK, PROTOCOL_REVISION


def _check_outputs(out, variants: list[str], trials: int) -> pl.DataFrame:
    df = pl.read_parquet(out / "trials.parquet")
    assert df.schema == pl.Schema(TRIAL_SCHEMA)
    assert df.height == len(variants) * trials
    assert sorted(set(df["variant"])) == sorted(variants)
    # the same seeds and friction draws for every variant
    for seed, g in df.group_by("seed"):
        assert g["friction_draw"].n_unique() == 1, seed
    table = (out / "table.md").read_text()
    assert (
        "| Method | Full-sequence success ↑ | Wipe completion (%) ↑ | Observed phase ambiguity ↓ | Stall ↓ |"
        in table
    )
    assert (out / "wiping.png").stat().st_size > 10_000
    protocol = json.loads((out / "protocol.json").read_text())
    assert (protocol["benchmark"], protocol["revision"]) == (BENCHMARK, PROTOCOL_REVISION)
    assert protocol["command"].startswith("tract eval") and protocol["config"]["time_limit_s"] > 0
    env = protocol["environment"]
    assert env["versions"]["mujoco"] == mujoco.__version__ and env["versions"]["torch"] == torch.__version__
    assert env["kernels"] == torch.backends.cpu.get_cpu_capability() and env["cpu"]
    for row in df.iter_rows(named=True):
        rrd = out / row["recording"]
        gamma = read_series(rrd, "route/gamma")
        accepted = read_series(rrd, "phase/accepted")
        raw = read_series(rrd, "phase/raw")
        assert gamma.height == accepted.height == raw.height == row["ticks"]
        g = np.array(gamma["scalars"].to_list())
        assert g.shape == (row["ticks"], 30) and np.all(np.diff(g, axis=1) >= -1e-9)  # monotone γ_j
        if row["variant"] == "TF":
            assert read_series(rrd, "integrator/s").height == row["ticks"]
        else:  # T_R: the integrator is off, so there is no s_t to log
            with pytest.raises(KeyError):
                read_series(rrd, "integrator/s")
        assert read_series(rrd, "board").height >= 2
        assert (out / row["board_start"]).is_file() and (out / row["board_end"]).is_file()
    return df


def test_eval_writes_every_output(tmp_path):
    root = random_checkpoints(tmp_path / "ckpt")
    out = tmp_path / "out"
    rc = main(
        [
            "eval",
            "--variants",
            "TF,TR",
            "--trials",
            "1",
            "--seed",
            "3",
            "--out",
            str(out),
            "--checkpoints",
            str(root),
            "--time-limit",
            "2",
            "--scene",
            "randomized",
            "--no-progress",
        ]
    )
    assert rc == 0
    df = _check_outputs(out, ["TF", "TR"], 1)
    assert df["scene"].to_list() == ["randomized"] * 2  # as the env reports it; the checkpoints saw none
    assert "## Friction: nominal, scene: randomized" in (out / "table.md").read_text()
    assert set(df["end_reason"]) <= {"time_limit", "stall", "diverged"}  # an untrained policy cannot finish
    assert not df["success"].any()
    assert df["duration_s"].max() <= 2.0 + 1e-9


def test_eval_rejects_bad_input(tmp_path, capsys):
    root = random_checkpoints(tmp_path / "ckpt")
    bad_scene = ["eval", "--variants", "TF", "--scene", "tilted", "--checkpoints", str(root)]
    assert main([*bad_scene, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--scene must be fixed or randomized, got 'tilted'" in err
    assert not (tmp_path / "o").exists()
    assert main(["eval", "--variants", "TX", "--out", str(tmp_path / "o")]) == 2
    assert main(["eval", "--variants", "A0", "--out", str(tmp_path / "o"), "--checkpoints", str(root)]) == 2
    assert "act" in capsys.readouterr().err  # A0's checkpoint directory is missing
    (root / "act").mkdir()  # a directory without weights is no checkpoint either
    assert main(["eval", "--variants", "A0", "--out", str(tmp_path / "o"), "--checkpoints", str(root)]) == 2
    assert f"missing checkpoints: {root / 'act' / 'model.safetensors'}" in capsys.readouterr().err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    assert (
        main(["eval", "--variants", "TF", "--out", str(tmp_path / "full"), "--checkpoints", str(root)]) == 2
    )


@pytest.mark.slow
def test_eval_two_trials_two_workers(tmp_path):
    root = random_checkpoints(tmp_path / "ckpt")
    out = tmp_path / "D"
    rc = main(
        [
            "eval",
            "--variants",
            "TF,TR",
            "--trials",
            "2",
            "--out",
            str(out),
            "--checkpoints",
            str(root),
            "--workers",
            "2",
            "--friction",
            "perturbed",
            "--no-progress",
        ]
    )
    assert rc == 0
    _check_outputs(out, ["TF", "TR"], 2)


@pytest.mark.slow
@pytest.mark.skipif(
    not (default_checkpoint_root() / "tract").is_dir(), reason="shipped checkpoints not trained yet"
)
def test_eval_shipped_checkpoints(tmp_path):
    out = tmp_path / "D"
    assert main(["eval", "--variants", "TF,TR", "--trials", "2", "--out", str(out), "--no-progress"]) == 0
    _check_outputs(out, ["TF", "TR"], 2)


def test_resume_keeps_the_finished_trials_and_refuses_another_protocol(tmp_path, capsys):
    root, other = random_checkpoints(tmp_path / "ckpt"), random_checkpoints(tmp_path / "other")
    out = tmp_path / "out"

    def sweep(trials: int, *, ckpt=root, limit: str = "1", to=out, resume: bool = True) -> list[str]:
        args = ["eval", "--variants", "TF", "--seed", "3", "--trials", str(trials), "--time-limit", limit]
        return [*args, "--checkpoints", str(ckpt), "--out", str(to), "--no-progress"] + ["--resume"] * resume

    assert main(sweep(1, resume=False)) == 0
    first = pl.read_parquet(out / "trials.parquet")
    assert main(sweep(2)) == 0
    assert "resuming: 1 of 2 trials finished earlier, 1 to run" in capsys.readouterr().out
    both = _check_outputs(out, ["TF"], 2)
    assert both["seed"].to_list() == [3, 4]
    assert both.head(1).equals(first)  # kept as it was, wall time included: not run again

    refused = {
        "another time limit": sweep(2, limit="2"),
        "trials it would drop": sweep(1),
        "other checkpoints": sweep(2, ckpt=other),
        "nothing to resume": sweep(2, to=tmp_path / "new"),
    }
    for why, args in refused.items():
        assert main(args) == 2, why
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--resume:" in err, (why, err)
    written = (out / "protocol.json").read_text()
    protocol = json.loads(written)
    protocol["environment"]["kernels"] = "NO_SUCH_ISA"  # as if run where torch dispatched other kernels
    (out / "protocol.json").write_text(json.dumps(protocol))
    assert main(sweep(2)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "other arithmetic (kernels NO_SUCH_ISA -> " in err, err
    (out / "protocol.json").write_text(written)
    assert pl.read_parquet(out / "trials.parquet").equals(both)  # no refusal touched the run
    assert not (tmp_path / "new").exists()

    assert main(sweep(2)) == 0
    assert "2 of 2 trials finished earlier, 0 to run" in capsys.readouterr().out
    assert pl.read_parquet(out / "trials.parquet").equals(both)
