"""Table I from reviews: majority of the latest verdicts, automated fallback and tie-break, and κ."""

from __future__ import annotations

import math

import pytest

from tract_core.eval.outputs import TRIALS, trials_frame
from tract_core.eval.reviews import AUTOMATED, HUMAN, HUMAN_TIE, cohen_kappa, table_from_reviews, trial_key
from tract_core.review_store import ReviewStore, Verdict


def test_kappa_hand_checked():
    # 50 items: yes/yes 20, yes/no 5, no/yes 10, no/no 15 -> p_o = 0.7, p_e = .5*.6 + .5*.4 = 0.5, κ = 0.4
    a = [True] * 25 + [False] * 25
    b = [True] * 20 + [False] * 5 + [True] * 10 + [False] * 15
    assert cohen_kappa(a, b) == pytest.approx(0.4)
    # three labels (None = not determinable): p_o = 3/4, p_e = (2·1 + 1·2 + 1·1)/16 = 5/16 -> κ = 7/11
    assert cohen_kappa([True, True, False, None], [True, False, False, None]) == pytest.approx(7 / 11)
    assert cohen_kappa([True, False], [False, True]) == pytest.approx(-1.0)
    assert cohen_kappa([True, False, True], [True, False, True]) == pytest.approx(1.0)
    assert math.isnan(cohen_kappa([False, False], [False, False]))  # p_e = 1: κ undefined
    with pytest.raises(ValueError):
        cohen_kappa([True], [])


def _row(variant: str, seed: int, ambiguity: bool | None, stall: bool = False) -> dict:
    trial_id = f"{variant}_nominal_{seed:04d}"
    return {
        "trial_id": trial_id,
        "variant": variant,
        "friction": "nominal",
        "seed": seed,
        "success": variant == "TF",
        "wipe_completion": 95.0 if variant == "TF" else 30.0,
        "ambiguity": ambiguity,
        "stall": stall,
        "ambiguity_source": "reviewer",
        "recording": f"recordings/{trial_id}.rrd",
    }


@pytest.fixture
def run(tmp_path):
    rows = [_row("TP", 0, True), _row("TP", 1, False), _row("TP", 2, None, stall=True)]
    rows += [_row("TF", s, False) for s in range(3)]
    out = tmp_path / "table1"
    out.mkdir()
    trials_frame(rows).write_parquet(out / TRIALS)
    return out


def _verdict(ambiguity, success=False, stall=False) -> Verdict:
    episode = {"category": "premature_advance", "start_s": 1.0, "end_s": 2.0} if ambiguity else {}
    return Verdict(ambiguity=ambiguity, stall=stall, success=success, **episode)


def test_table_from_reviews(run, tmp_path):
    store = ReviewStore(tmp_path / "reviews.sqlite")

    def submit(trial: str, reviewer: str, verdict: Verdict, base: int | None = None) -> None:
        key = trial_key(run, trial)
        store.submit(store.opaque(key), key, reviewer, verdict, base, blind=base is None)

    submit("TP_nominal_0001", "ana", _verdict(True))  # both override the automated "no"
    submit("TP_nominal_0001", "ben", _verdict(True))
    submit("TP_nominal_0002", "ana", _verdict(None, stall=True))  # a tie: N/D vs no
    submit("TP_nominal_0002", "ben", _verdict(False, stall=True))
    submit("TF_nominal_0000", "ana", _verdict(False, success=True))
    submit("TF_nominal_0000", "ana", _verdict(False, success=False), base=1)  # only the latest counts

    result = table_from_reviews(run, tmp_path / "reviews.sqlite")
    t = {r["trial_id"]: r for r in result.trials.iter_rows(named=True)}
    assert t["TP_nominal_0001"]["ambiguity"] is True and t["TP_nominal_0001"]["ambiguity_source"] == HUMAN
    assert t["TP_nominal_0001"]["automated_ambiguity"] is False
    assert t["TP_nominal_0002"]["ambiguity"] is None  # the tie keeps the automated N/D
    assert t["TP_nominal_0002"]["ambiguity_source"] == HUMAN_TIE
    assert t["TP_nominal_0002"]["reviewer_ids"] == ["ana", "ben"]
    assert t["TF_nominal_0000"]["success"] is False and t["TF_nominal_0000"]["ambiguity_source"] == HUMAN
    assert (
        t["TF_nominal_0001"]["ambiguity_source"] == "reviewer" and t["TF_nominal_0001"]["reviewer_ids"] == []
    )

    s = {r["variant"]: r for r in result.summary.iter_rows(named=True)}
    assert (s["TP"]["ambiguity_k"], s["TP"]["ambiguity_n"]) == (2, 2)  # TP0 automated, TP1 human; TP2 N/D
    assert (s["TF"]["success_k"], s["TF"]["success_n"]) == (2, 3)
    assert "| T_P: raw phase switching | 0/3" in result.markdown
    assert "3 of 6 trials come from human reviewers (1 with a tie" in result.markdown

    k = {(r["rater_a"], r["rater_b"], r["verdict"]): r for r in result.agreement.iter_rows(named=True)}
    # ana vs ben, ambiguity on TP1, TP2: [yes, N/D] vs [yes, no] -> p_o = 1/2, p_e = 1/4, κ = 1/3
    assert k["ana", "ben", "ambiguity"]["n"] == 2
    assert k["ana", "ben", "ambiguity"]["kappa"] == pytest.approx(1 / 3)
    # ana vs automated on TP1, TP2, TF0: [yes, N/D, no] vs [no, N/D, no] -> p_o = 2/3, p_e = 1/3, κ = 1/2
    assert k["ana", AUTOMATED, "ambiguity"]["kappa"] == pytest.approx(0.5)
    assert k["ana", AUTOMATED, "success"]["observed"] == pytest.approx(2 / 3)  # ana overrode TF0
    assert ("ben", AUTOMATED, "stall") in k and ("ana", "ben", "success") in k


def test_no_reviews_is_the_automated_table(run, tmp_path):
    ReviewStore(tmp_path / "reviews.sqlite")
    result = table_from_reviews(run, tmp_path / "reviews.sqlite")
    assert set(result.trials["ambiguity_source"]) == {"reviewer"}
    assert result.agreement.is_empty() and "No trial has been reviewed yet." in result.markdown
    with pytest.raises(FileNotFoundError, match="no review database"):
        table_from_reviews(run, tmp_path / "missing.sqlite")
