"""Table I, its Wilson intervals, the verdict seam and the wiping figure, from constructed trial rows."""

from __future__ import annotations

import cv2
import numpy as np
import polars as pl
import pytest

from tract_core.eval.figure import representative
from tract_core.eval.outputs import TRIAL_SCHEMA, trials_frame, write_tables
from tract_core.eval.table import HEADER, apply_verdicts, format_table, summarise

# (variant, wipe completions, successes, ambiguity verdicts, stalls): the paper's T_R and T_F rows
PAPER = {
    "TR": ([77.08] * 4 + [64.44, 98.60] + [70.0, 80.0, 75.0, 90.0], 6, [False] * 10, 4),
    "TF": ([99.0] * 8 + [88.75, 100.0], 10, [False] * 10, 0),
    "A0": ([0.0] * 10, 0, [None] * 10, 10),
}


def _rows(tmp_path, scene: str = "fixed") -> list[dict]:
    rng = np.random.default_rng(0)
    (tmp_path / "boards").mkdir(exist_ok=True)
    rows = []
    for variant, (wipes, k_success, ambiguity, k_stall) in PAPER.items():
        for i, (w, amb) in enumerate(zip(wipes, ambiguity, strict=True)):
            tid = f"{variant}_nominal_{i:04d}"
            for name in ("start", "end"):
                img = rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)
                cv2.imwrite(str(tmp_path / "boards" / f"{tid}_{name}.png"), img)
            rows.append(
                {
                    "trial_id": tid,
                    "variant": variant,
                    "friction": "nominal",
                    "scene": scene,
                    "seed": i,
                    "success": i < k_success,
                    "wipe_completion": w,
                    "ambiguity": amb,
                    "stall": i >= 10 - k_stall,
                    "end_reason": "stall" if i >= 10 - k_stall else "completed",
                    "rule_hits": [],
                    "pending_checks": [],
                    "ambiguity_source": "reviewer",
                    "board_start": f"boards/{tid}_start.png",
                    "board_end": f"boards/{tid}_end.png",
                }
            )
    return rows


def test_summary_matches_counts(tmp_path):
    s = summarise(trials_frame(_rows(tmp_path)))
    tr = s.filter(pl.col("variant") == "TR").row(0, named=True)
    assert (tr["success_k"], tr["success_n"], tr["stall_k"], tr["ambiguity_k"]) == (6, 10, 4, 0)
    assert tr["wipe_median"] == pytest.approx(77.08)
    assert (tr["wipe_min"], tr["wipe_max"]) == (64.44, 98.60)
    assert (tr["success_lo"], tr["success_hi"]) == pytest.approx((0.312674, 0.831820), abs=1e-6)
    a0 = s.filter(pl.col("variant") == "A0").row(0, named=True)
    assert a0["ambiguity_n"] == 0  # unassigned everywhere


def test_markdown_has_table_one_columns(tmp_path):
    md = format_table(summarise(trials_frame(_rows(tmp_path))))
    assert HEADER in md
    assert "## Friction: nominal, scene: fixed (10 trials per variant)" in md
    lines = {line.split(" | ")[0]: line for line in md.splitlines() if line.startswith("| ")}
    assert lines["| T_R: TRACT, integrator off"] == (
        "| T_R: TRACT, integrator off | 6/10 (31.3–83.2%) | 77.08 [64.44, 98.60] | 0/10 (0.0–27.8%) "
        "| 4/10 (16.8–68.7%) |"
    )
    assert "| T_F: full TRACT | 10/10 (72.2–100.0%) | 99.00 [88.75, 100.00] |" in lines["| T_F: full TRACT"]
    assert lines["| A0: ACT"].split(" | ")[3] == "N/D"


def test_each_scene_gets_its_own_table(tmp_path):
    rows = _rows(tmp_path) + [r | {"trial_id": f"{r['trial_id']}_r"} for r in _rows(tmp_path, "randomized")]
    s = summarise(trials_frame(rows))
    assert s.select("scene", "variant").rows() == [
        (scene, v) for scene in ("fixed", "randomized") for v in ("TR", "TF", "A0")
    ]
    md = format_table(s)
    fixed, randomized = md.index("scene: fixed"), md.index("scene: randomized")
    assert md.count("| T_R: TRACT, integrator off") == 2 and fixed < randomized


def test_verdicts_from_another_source_replace_the_reviewer(tmp_path):
    trials = trials_frame(_rows(tmp_path))
    human = pl.DataFrame({"trial_id": ["A0_nominal_0000", "TR_nominal_0001"], "ambiguity": [True, True]})
    merged = apply_verdicts(trials, human, source="human")
    s = summarise(merged)
    assert s.filter(pl.col("variant") == "TR")["ambiguity_k"].item() == 1
    a0 = s.filter(pl.col("variant") == "A0").row(0, named=True)
    assert (a0["ambiguity_k"], a0["ambiguity_n"]) == (1, 1)
    assert merged.filter(pl.col("ambiguity_source") == "human").height == 2
    assert merged["success"].to_list() == trials["success"].to_list()  # columns it does not give stay
    with pytest.raises(ValueError, match="unknown trials"):
        apply_verdicts(trials, pl.DataFrame({"trial_id": ["nope"], "stall": [True]}), source="human")


def test_representative_is_closest_to_the_median(tmp_path):
    trials = trials_frame(_rows(tmp_path))
    rep = representative(trials.filter(pl.col("variant") == "TR"))
    assert rep["wipe_completion"] == pytest.approx(77.08) and rep["seed"] == 0


def test_outputs_written_and_read_back(tmp_path):
    trials = trials_frame(_rows(tmp_path))
    trials.write_parquet(tmp_path / "trials.parquet")
    back = pl.read_parquet(tmp_path / "trials.parquet")
    assert back.schema == pl.Schema(TRIAL_SCHEMA) and back.height == 30
    paths = write_tables(back, tmp_path)
    fig = cv2.imread(str(paths["figure"]))
    assert fig is not None and fig.shape[0] > 300 and fig.shape[1] > 300
    assert "77.08 [64.44, 98.60]" in paths["table"].read_text()
