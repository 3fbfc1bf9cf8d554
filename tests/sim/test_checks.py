"""Smoke tests of the physics-only checks (``tract bench expert|holder|visibility|friction``) on one seed."""

import json
from itertools import pairwise

import pytest

from tract_core.sim import checks
from tract_core.world import CAMERAS

pytestmark = pytest.mark.slow


def test_expert_table():
    out = checks.expert_table([0], ["nominal"], ["fixed", "randomized"])
    assert set(out["table"]) == {"nominal/fixed", "nominal/randomized"}
    for row in out["table"].values():
        assert row["n"] == 1 and row["success"] == 1 and row["failed_seeds"] == []
        assert row["wipe_completion"][0] >= 95.0
    json.dumps(out)


def test_holder_check_seats_a_tool_released_off_its_slot():
    out = checks.holder_check(seeds=[100], offset=0.02)
    assert out["offset_m"] == 0.02 and out["n"] == 1
    assert out["seated"] == 1 and out["not_seated"] == []
    assert out["final_xy_error_mm"][0] < 15.0 and abs(out["final_height_error_mm"][0]) < 5.0
    json.dumps(out)


def test_visibility_table():
    """At the expert's first inspection pose, residual dirt changes the overhead view more the more of
    it there is, and the expert's ink reading grows with it."""
    out = checks.visibility_table([0])
    table = out["table"]
    assert list(table) == ["3%", "5%", "10%", "20%"]
    for view in CAMERAS:
        assert all(view in row for row in table.values())
    overhead = [row["overhead"][0] for row in table.values()]
    ink = [row["overhead_ink_cm2"][0] for row in table.values()]
    assert overhead[0] > 0 and all(b >= a for a, b in pairwise(overhead))
    assert all(b > a for a, b in pairwise(ink))
    json.dumps(out)


def test_precondition_table():
    out = checks.precondition_table([0])
    table = out["table"]
    assert set(table) == {f"{f}/{m}" for f in ("nominal", "perturbed", "top") for m in checks.MODES}
    assert len(table) == 9
    for key, row in table.items():
        assert 0.0 <= row["dirt_left_pct"][0] <= 100.0 and row["pad_over_attractor_path"][0] > 0.0
        if not key.endswith("/integrator"):
            assert row["s_max"] == [0.0, 0.0, 0.0]  # only the integrator has a correction scale
    # friction suppresses the replayed motion: the pad covers less of the attractor's path at top friction
    assert (
        table["top/open_loop"]["pad_over_attractor_path"][0]
        < table["nominal/open_loop"]["pad_over_attractor_path"][0]
    )
    json.dumps(out)
