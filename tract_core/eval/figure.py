"""The wiping figure (paper Fig. 3): median wipe completion with min-max whiskers, and board thumbnails.

One block per friction condition: bars give each variant's median wipe completion, whiskers its
full [minimum, maximum] range, dots the individual trials; under each bar, the start and end
top-down board images of that variant's representative trial, the one whose completion is closest
to the median (ties: the lowest seed).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import polars as pl
from matplotlib.figure import Figure

from tract_core.eval.table import METHODS


def representative(group: pl.DataFrame) -> dict | None:
    """The trial closest to the group's median wipe completion, or None if none has one."""
    scored = group.filter(pl.col("wipe_completion").is_not_null())
    if scored.is_empty():
        return None
    median = scored["wipe_completion"].median()
    return (
        scored.with_columns((pl.col("wipe_completion") - median).abs().alias("_d"))
        .sort("_d", "seed")
        .row(0, named=True)
    )


def _image(out_dir: Path, rel: str | None) -> np.ndarray | None:
    if rel is None:
        return None
    img = cv2.imread(str(out_dir / rel), cv2.IMREAD_COLOR)
    return None if img is None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def wiping_figure(trials: pl.DataFrame, out_dir: Path, path: Path) -> Path:
    """Draw the figure for ``trials`` (board image paths relative to ``out_dir``) into ``path``."""
    frictions = trials["friction"].unique(maintain_order=True).to_list()
    variants = trials["variant"].unique(maintain_order=True).to_list()
    V = len(variants)
    fig = Figure(figsize=(max(6.0, 1.7 * V), 5.2 * len(frictions)), layout="constrained")
    blocks = np.atleast_1d(fig.subfigures(len(frictions), 1))
    rng = np.random.default_rng(0)  # dot jitter only
    for block, friction in zip(blocks, frictions, strict=True):
        rows = trials.filter(pl.col("friction") == friction)
        gs = block.add_gridspec(3, V, height_ratios=(2.2, 1, 1))
        ax = block.add_subplot(gs[0, :])
        for x, variant in enumerate(variants):
            g = rows.filter(pl.col("variant") == variant)
            w = g["wipe_completion"].drop_nulls().to_numpy()
            if len(w):
                med = float(np.median(w))
                ax.bar(x, med, width=0.6, color="#4c78a8", alpha=0.85)
                ax.errorbar(x, med, yerr=[[med - w.min()], [w.max() - med]], color="k", capsize=6, lw=1.2)
                ax.scatter(x + rng.uniform(-0.15, 0.15, len(w)), w, s=9, color="#f58518", zorder=3)
                ax.text(x, 102, f"{med:.1f}", ha="center", va="bottom", fontsize=8)
            rep = representative(g)
            for r, key in ((1, "board_start"), (2, "board_end")):
                tax = block.add_subplot(gs[r, x])
                img = _image(out_dir, rep[key]) if rep is not None else None
                if img is not None:
                    tax.imshow(img)
                tax.set_xticks([])
                tax.set_yticks([])
                if x == 0:
                    tax.set_ylabel("start" if r == 1 else "end", fontsize=9)
                if r == 2 and rep is not None:
                    tax.set_xlabel(f"seed {rep['seed']}: {rep['wipe_completion']:.1f}%", fontsize=8)
        ax.set_xticks(range(V), [METHODS.get(v, v).split(":")[0] for v in variants])
        ax.set_xlim(-0.6, V - 0.4)
        ax.set_ylim(min(0.0, float(rows["wipe_completion"].min() or 0.0)) - 2, 110)
        ax.set_ylabel("wipe completion (%)")
        n = rows.group_by("variant").len()["len"].max()
        ax.set_title(f"friction: {friction} — median, [min, max] over {n} trials per variant", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    path = Path(path)
    fig.savefig(path, dpi=110)
    return path
