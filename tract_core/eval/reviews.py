"""Table I from the external review, and how far the reviewers agree (Cohen's κ).

A trial's verdicts (success, observed phase ambiguity, stall) come from its human reviewers when it
has any, each reviewer's latest annotation counting once (:mod:`tract_core.review_store`): the
majority label wins, ambiguity's "not determinable" (null) being a label of its own; a tie takes the
automated reviewer's label for that verdict. A trial nobody reviewed keeps the automated reviewer's
verdicts. ``ambiguity_source`` says which, per trial: ``human``, ``human+automated`` (a tie was
broken) or the evaluation's own ``reviewer`` (automated). Wipe completion is always the image
metric. The table itself is the evaluation's (:func:`tract_core.eval.table.format_table`).

Agreement between two raters on one verdict, over the trials both rated, is Cohen's κ (Cohen 1960):

    κ = (p_o − p_e) / (1 − p_e),   p_o = Σ_k n_kk / n,   p_e = Σ_k (n_k· / n)(n_·k / n)

for every pair of human reviewers and for every reviewer against the automated reviewer.
scikit-learn (which has ``cohen_kappa_score``) is not a dependency, so it is written out here.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import polars as pl

from tract_core.eval.outputs import TRIALS
from tract_core.eval.table import apply_verdicts, format_table, summarise
from tract_core.review_store import Annotation, ReviewStore

JUDGED: tuple[str, ...] = ("success", "ambiguity", "stall")
HUMAN = "human"
HUMAN_TIE = "human+automated"
AUTOMATED = "automated"  # the automated reviewer's name as a rater


def trial_key(eval_dir: str | Path, trial_id: str) -> str:
    """The review store's key of one evaluation trial: ``eval:<directory name>/<trial_id>``."""
    return f"eval:{Path(eval_dir).resolve().name}/{trial_id}"


def load_trials(eval_dir: str | Path) -> pl.DataFrame:
    """``trials.parquet`` of one `tract eval` output directory (one from before scenes: scene null)."""
    path = Path(eval_dir) / TRIALS
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: not a `tract eval` output directory")
    trials = pl.read_parquet(path)
    if "scene" not in trials.columns:
        trials = trials.with_columns(scene=pl.lit(None, pl.String))
    return trials


def cohen_kappa(a: Sequence[Hashable], b: Sequence[Hashable]) -> float:
    """κ of two raters' labels for the same items (any hashable labels; NaN if p_e = 1)."""
    if len(a) != len(b) or not a:
        raise ValueError(f"κ needs two equally long, non-empty label lists, got {len(a)} and {len(b)}")
    n = len(a)
    p_o = sum(x == y for x, y in zip(a, b, strict=True)) / n
    ca, cb = Counter(a), Counter(b)
    p_e = sum(ca[k] * cb[k] for k in ca) / (n * n)
    return float("nan") if p_e == 1.0 else (p_o - p_e) / (1.0 - p_e)


def _majority(votes: list, automated: object) -> tuple[object, bool]:
    """The most frequent label, or ``automated`` (and True) when several share the top count."""
    counts = Counter(votes).most_common()
    if len(counts) > 1 and counts[0][1] == counts[1][1]:
        return automated, True
    return counts[0][0], False


@dataclass(frozen=True)
class ReviewedTable:
    trials: pl.DataFrame  # trials.parquet with verdicts from the review + automated_* and reviewer columns
    summary: pl.DataFrame  # tract_core.eval.table.summarise of it
    agreement: pl.DataFrame  # rater_a, rater_b, verdict, n, observed, kappa
    markdown: str  # Table I, where its verdicts came from, and the agreement table


def _annotations(trials: pl.DataFrame, eval_dir: Path, store: ReviewStore) -> dict[str, list[Annotation]]:
    """The latest annotation of every reviewer, by the evaluation's trial id."""
    by_public = {store.opaque(trial_key(eval_dir, t)): t for t in trials["trial_id"]}
    out: dict[str, list[Annotation]] = {}
    for ann in store.latest():
        if ann.trial_id in by_public:
            out.setdefault(by_public[ann.trial_id], []).append(ann)
    return out


def _human_verdicts(trials: pl.DataFrame, reviews: dict[str, list[Annotation]]) -> pl.DataFrame:
    rows = []
    for row in trials.filter(pl.col("trial_id").is_in(list(reviews))).iter_rows(named=True):
        anns = reviews[row["trial_id"]]
        out: dict = {"trial_id": row["trial_id"], "reviewer_ids": sorted(a.reviewer for a in anns)}
        tied = False
        for name in JUDGED:
            out[name], tie = _majority([getattr(a.verdict, name) for a in anns], row[name])
            tied |= tie
        rows.append(out | {"source": HUMAN_TIE if tied else HUMAN})
    schema = {"trial_id": pl.String, "reviewer_ids": pl.List(pl.String)} | {n: pl.Boolean for n in JUDGED}
    return pl.DataFrame(rows, schema=schema | {"source": pl.String})


def _agreement(trials: pl.DataFrame, reviews: dict[str, list[Annotation]]) -> pl.DataFrame:
    labels: dict[tuple[str, str], dict[str, object]] = {}  # (rater, verdict) -> trial -> label
    for row in trials.iter_rows(named=True):
        t = row["trial_id"]
        for name in JUDGED:
            labels.setdefault((AUTOMATED, name), {})[t] = row[name]
            for ann in reviews.get(t, []):
                labels.setdefault((ann.reviewer, name), {})[t] = getattr(ann.verdict, name)
    humans = sorted({r for r, _ in labels} - {AUTOMATED})
    pairs = [*combinations(humans, 2), *((h, AUTOMATED) for h in humans)]
    rows = []
    for ra, rb in pairs:
        for name in JUDGED:
            a, b = labels[ra, name], labels[rb, name]
            common = sorted(set(a) & set(b))
            if not common:
                continue
            la, lb = [a[t] for t in common], [b[t] for t in common]
            observed = sum(x == y for x, y in zip(la, lb, strict=True)) / len(common)
            rows.append(
                {"rater_a": ra, "rater_b": rb, "verdict": name, "n": len(common), "observed": observed}
                | {"kappa": cohen_kappa(la, lb)}
            )
    schema = {"rater_a": pl.String, "rater_b": pl.String, "verdict": pl.String, "n": pl.Int64}
    return pl.DataFrame(rows, schema=schema | {"observed": pl.Float64, "kappa": pl.Float64})


def _markdown(table: str, trials: pl.DataFrame, agreement: pl.DataFrame) -> str:
    src = Counter(trials["ambiguity_source"].to_list())
    human = src[HUMAN] + src[HUMAN_TIE]
    parts = [
        table,
        f"Verdicts of {human} of {len(trials)} trials come from human reviewers ({src[HUMAN_TIE]} with a tie "
        f"broken by the automated reviewer); the other {len(trials) - human} keep the automated reviewer's.",
        "",
        "## Agreement (Cohen's κ)",
        "",
    ]
    if agreement.is_empty():
        return "\n".join([*parts, "No trial has been reviewed yet.", ""])
    parts += ["| Raters | Verdict | Trials | Agreement | κ |", "|---|---|---|---|---|"]
    for r in agreement.iter_rows(named=True):
        kappa = "undefined (one label only)" if r["kappa"] != r["kappa"] else f"{r['kappa']:.2f}"
        raters = f"{r['rater_a']} vs {r['rater_b']}"
        parts.append(f"| {raters} | {r['verdict']} | {r['n']} | {100 * r['observed']:.0f}% | {kappa} |")
    return "\n".join([*parts, ""])


def table_from_reviews(eval_dir: str | Path, db: str | Path | ReviewStore) -> ReviewedTable:
    """Table I of one `tract eval` directory with the reviewers' verdicts (see the module docstring)."""
    eval_dir = Path(eval_dir)
    if not isinstance(db, ReviewStore):
        if not Path(db).is_file():
            raise FileNotFoundError(f"no review database at {db}")
        db = ReviewStore(db)
    trials = load_trials(eval_dir)
    reviews = _annotations(trials, eval_dir, db)
    human = _human_verdicts(trials, reviews)
    automated = trials.with_columns(*[pl.col(n).alias(f"automated_{n}") for n in JUDGED])
    out = automated
    for source in (HUMAN, HUMAN_TIE):
        out = apply_verdicts(out, human.filter(pl.col("source") == source), source)
    no_one = pl.lit([], dtype=pl.List(pl.String))
    out = out.join(human.select("trial_id", "reviewer_ids"), on="trial_id", how="left").with_columns(
        pl.col("reviewer_ids").fill_null(no_one)
    )
    summary = summarise(out)
    agreement = _agreement(trials, reviews)
    table = format_table(summary, "Table I (simulation, from the external review)")
    return ReviewedTable(out, summary, agreement, _markdown(table, out, agreement))
