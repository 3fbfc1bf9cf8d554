"""A correct procedure passes the evaluation: the scripted expert, closed loop through the real runtime."""

from __future__ import annotations

import pytest
from eval_standins import ExpertPolicy

from tract_core.eval.protocol import EvalConfig, TrialSpec
from tract_core.eval.trial import run_trial
from tract_core.rerun_log import read_series
from tract_core.runtime import ControlLoop
from tract_core.sim.env import EnvConfig, WipeEnv


@pytest.fixture(scope="module")
def env():
    e = WipeEnv(EnvConfig(time_limit=1800))
    yield e
    e.close()


def test_expert_trial_succeeds_without_ambiguity_or_stall(env, tmp_path):
    seed = 2  # perturbed friction, one P4 -> P2 re-wipe (inspections read 2.45, then 0.00 cm²)
    policy = ExpertPolicy(env, lambda: loop.info, seed=seed)
    loop = ControlLoop(env, policy, "A1")
    row = run_trial(loop, TrialSpec("A1", "perturbed", seed), EvalConfig(), tmp_path)
    assert row["end_reason"] == "completed" and row["success"], row["failure_reason"]
    assert row["phase_sequence"] == [0, 1, 2, 3, 4, 2, 3, 4, 5] and row["reworks"] == 1
    # the expert re-wiped because its first wipe left ink; the re-wipe removed most of what was left
    assert row["final_dirt"] < row["first_wipe_dirt"] < 0.1
    assert row["rule_hits"] == [] and row["pending_checks"] == [] and row["ambiguity"] is False
    assert not row["stall"]
    assert row["tool_xy_error_mm"] < 15.0 and abs(row["tool_z_error_mm"]) < 5.0  # _tool_returned's bounds
    # the end board is unoccluded (tool back in its holder): the image metric agrees with the dirt mask
    assert row["wipe_completion"] == pytest.approx(row["state_wipe_completion"], abs=1.0)
    assert row["wipe_completion"] > 95.0
    rrd = tmp_path / row["recording"]
    accepted = read_series(rrd, "phase/accepted")["scalars"].list.first().to_numpy()
    oracle = read_series(rrd, "phase/oracle")["scalars"].list.first().to_numpy()
    assert len(accepted) == len(oracle) == row["ticks"]
    assert accepted[-1] == oracle[-1] == 5 and accepted[0] == 0
    events = read_series(rrd, "events/run")["text"].explode().to_list()
    assert events[-1] == "trial ended: completed"
