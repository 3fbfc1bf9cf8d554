"""Table I from per-trial verdicts: success k/N, wipe completion median [min, max], ambiguity k/N, stall k/N.

The table reads only four verdict columns of the trials table (``success``, ``wipe_completion``,
``ambiguity``, ``stall``), whatever produced them: the automated reviewer by default, or any other
source through :func:`apply_verdicts` (the human review page). Every rate also gets its 95 % Wilson
interval. An ambiguity verdict may be null (unassigned: the trial ended before a cross-phase pattern
was observable); the ambiguity rate counts assigned trials only, and a variant with none is N/D, as in
the paper.
"""

from __future__ import annotations

import polars as pl

from tract_core.eval.wilson import wilson_interval

METHODS: dict[str, str] = {
    "A0": "A0: ACT",
    "A1": "A1: ACT + current phase",
    "TP": "T_P: raw phase switching",
    "TU": "T_U: flat chunk, integrator on",
    "TR": "T_R: TRACT, integrator off",
    "TF": "T_F: full TRACT",
}
VERDICTS: tuple[str, ...] = ("success", "wipe_completion", "ambiguity", "stall")
HEADER = (
    "| Method | Full-sequence success ↑ | Wipe completion (%) ↑ | Observed phase ambiguity ↓ | Stall ↓ |\n"
    "|---|---|---|---|---|"
)


def apply_verdicts(trials: pl.DataFrame, verdicts: pl.DataFrame, source: str) -> pl.DataFrame:
    """Replace verdicts trial by trial: every trial listed in ``verdicts`` (by ``trial_id``) takes its
    values, nulls included, for each verdict column ``verdicts`` has; ``ambiguity_source`` becomes
    ``source`` on those rows. Unlisted trials keep theirs."""
    cols = [c for c in VERDICTS if c in verdicts.columns]
    unknown = set(verdicts["trial_id"]) - set(trials["trial_id"])
    if unknown:
        raise ValueError(f"verdicts for unknown trials: {sorted(unknown)[:5]}")
    v = verdicts.select("trial_id", *[pl.col(c).alias(f"{c}__new") for c in cols]).with_columns(
        pl.lit(True).alias("__listed")
    )
    out = trials.join(v, on="trial_id", how="left")
    listed = pl.col("__listed").fill_null(False)
    out = out.with_columns(
        *[pl.when(listed).then(pl.col(f"{c}__new")).otherwise(pl.col(c)).alias(c) for c in cols],
        pl.when(listed).then(pl.lit(source)).otherwise(pl.col("ambiguity_source")).alias("ambiguity_source"),
    )
    return out.drop([f"{c}__new" for c in cols] + ["__listed"])


def _rate(values: list[bool | None]) -> tuple[int, int, float, float]:
    assigned = [bool(v) for v in values if v is not None]
    k, n = sum(assigned), len(assigned)
    lo, hi = wilson_interval(k, n) if n else (float("nan"), float("nan"))
    return k, n, lo, hi


def summarise(trials: pl.DataFrame) -> pl.DataFrame:
    """One row per (scene, friction, variant), in order of first appearance, with counts and intervals."""
    rows = []
    for (scene, friction, variant), g in trials.group_by("scene", "friction", "variant", maintain_order=True):
        wipe = g["wipe_completion"].drop_nulls()
        row: dict = {"scene": scene, "friction": friction, "variant": variant, "n": len(g)}
        for name in ("success", "ambiguity", "stall"):
            k, n, lo, hi = _rate(g[name].to_list())
            row |= {f"{name}_k": k, f"{name}_n": n, f"{name}_lo": lo, f"{name}_hi": hi}
        row |= {
            "wipe_n": len(wipe),
            "wipe_median": wipe.median() if len(wipe) else None,
            "wipe_min": wipe.min() if len(wipe) else None,
            "wipe_max": wipe.max() if len(wipe) else None,
        }
        rows.append(row)
    return pl.DataFrame(rows)


def _rate_cell(row: dict, name: str) -> str:
    k, n, total = row[f"{name}_k"], row[f"{name}_n"], row["n"]
    if n == 0:
        return "N/D"
    cell = f"{k}/{n} ({100 * row[f'{name}_lo']:.1f}–{100 * row[f'{name}_hi']:.1f}%)"
    return cell if n == total else f"{cell}; {total - n} N/D"


def _wipe_cell(row: dict) -> str:
    if row["wipe_n"] == 0:
        return "N/D"
    cell = f"{row['wipe_median']:.2f} [{row['wipe_min']:.2f}, {row['wipe_max']:.2f}]"
    return cell if row["wipe_n"] == row["n"] else f"{cell}; {row['n'] - row['wipe_n']} undefined"


def format_table(summary: pl.DataFrame, title: str = "Table I (simulation)") -> str:
    """Markdown: one Table I per scene and friction condition; rates as k/N (95 % Wilson interval)."""
    parts = [f"# {title}", ""]
    for (scene, friction), block in summary.group_by("scene", "friction", maintain_order=True):
        n = "/".join(map(str, sorted(set(block["n"]))))
        where = f"Friction: {friction}, scene: {scene or 'not recorded'}"
        parts += [f"## {where} ({n} trials per variant)", "", HEADER]
        for row in block.iter_rows(named=True):
            cells = (
                METHODS.get(row["variant"], row["variant"]),
                _rate_cell(row, "success"),
                _wipe_cell(row),
                _rate_cell(row, "ambiguity"),
                _rate_cell(row, "stall"),
            )
            parts.append("| " + " | ".join(cells) + " |")
        parts.append("")
    parts += [
        "Rates are k/N with the 95 % Wilson score interval in parentheses. Wipe completion is the "
        "median [minimum, maximum] over the trials. N/D: the trial ended before a cross-phase action "
        "pattern became observable, so no ambiguity verdict was assigned (the paper's dagger).",
        "",
    ]
    return "\n".join(parts)
