"""`tract eval`: closed-loop trials of the paper's variants -> trials.parquet, table.md, wiping.png, .rrd.

    tract eval --variants A0,A1,TP,TU,TR,TF --trials N --seed S --friction nominal|perturbed|both
               [--scene fixed|randomized] --out DIR [--workers W] [--checkpoints DIR]
               [--time-limit SECONDS] [--no-record] [--backend local|ray [--address ADDR]] [--resume]
    tract eval --from-reviews DIR [--reviews recordings/reviews.sqlite]

Trial i of every variant and condition uses seed S + i. docs/evaluation.md has the protocol.
``--backend ray`` runs each trial as a Ray task (docs/evaluation.md, "Running on a cluster"); the
rows are the same on every backend. Ctrl-C writes the outputs of the trials that finished; the
same command with ``--resume`` keeps them and runs the rest (:mod:`tract_core.eval.resume`).
``--from-reviews`` recomputes Table I of an earlier run from the review page's verdicts
(docs/review.md), falling back to the automated reviewer where no human reviewed, and writes
``table_reviewed.md`` beside it.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import replace
from pathlib import Path

from tract_core import backend
from tract_core.errors import UsageError
from tract_core.eval.checkpoints import check_checkpoints, default_checkpoint_root
from tract_core.eval.outputs import TRIALS, write_outputs
from tract_core.eval.protocol import (
    TEST_SEED,
    VALIDATION_SEED,
    EvalConfig,
    TrialSpec,
    parse_friction,
    parse_variants,
    trial_specs,
)
from tract_core.eval.resume import finished_rows
from tract_core.eval.runner import SweepInterrupted, discard_unfinished, run_trials
from tract_core.world import parse_scene


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--variants", default="A0,A1,TP,TU,TR,TF", help="comma-separated (default: all six)")
    parser.add_argument(
        "--trials", type=int, default=10, help="trials per variant and condition (default 10)"
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=VALIDATION_SEED,
        help=f"trial i uses episode seed SEED + i (default {VALIDATION_SEED}, the validation range; "
        f"reported tables use {TEST_SEED}, the test range)",
    )
    parser.add_argument("--friction", default="nominal", help="nominal, perturbed or both (default nominal)")
    parser.add_argument("--scene", default="fixed", help="fixed or randomized holder pose (default fixed)")
    parser.add_argument("--out", type=Path, help="output directory (new or empty)")
    backend.add_arguments(parser, "trials")
    parser.add_argument(
        "--gpus-per-trial", type=float, default=0.0, help="GPUs each Ray task declares (default 0: CPU)"
    )
    parser.add_argument(
        "--checkpoints",
        type=Path,
        default=None,
        help="checkpoint root holding <arch>/ dirs (default: shipped)",
    )
    parser.add_argument("--time-limit", type=float, default=EvalConfig.time_limit_s, help="seconds per trial")
    parser.add_argument("--no-record", action="store_true", help="skip the per-trial .rrd recordings")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="--out holds an interrupted run of this command: keep its finished trials, run the rest",
    )
    parser.add_argument(
        "--from-reviews", type=Path, metavar="DIR", help="recompute Table I of DIR from the reviews"
    )
    parser.add_argument(
        "--reviews", type=Path, default=Path("recordings/reviews.sqlite"), help="review database"
    )


def _from_reviews(eval_dir: Path, db: Path) -> int:
    from tract_core.eval.reviews import table_from_reviews

    if not (eval_dir / TRIALS).is_file():
        raise UsageError(f"{eval_dir} holds no {TRIALS}: run `tract eval --out {eval_dir}` first")
    reviewed = table_from_reviews(eval_dir, db)
    (eval_dir / "table_reviewed.md").write_text(reviewed.markdown)
    print(reviewed.markdown)
    return 0


def _in_spec_order(specs: list[TrialSpec], kept: dict[str, dict], new: list[dict]) -> list[dict]:
    by_id = {**kept, **{row["trial_id"]: row for row in new}}
    return [by_id[s.trial_id] for s in specs if s.trial_id in by_id]


def run(args: argparse.Namespace) -> int:
    if args.from_reviews is not None:
        return _from_reviews(args.from_reviews, args.reviews)
    if args.out is None:
        raise UsageError("--out is required (or --from-reviews DIR)")
    variants = parse_variants(args.variants)
    specs = trial_specs(
        variants, parse_friction(args.friction), args.trials, args.seed, parse_scene(args.scene)
    )
    if args.time_limit <= 0:
        raise UsageError(f"--time-limit must be positive, got {args.time_limit}")
    where = backend.from_args(args, num_gpus=args.gpus_per_trial)
    root = args.checkpoints or default_checkpoint_root()
    check_checkpoints(root, variants)
    out: Path = args.out
    config = replace(EvalConfig(), time_limit_s=args.time_limit, record=not args.no_record)
    if args.resume:
        kept = finished_rows(out, specs, config, root)
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FileExistsError(f"{out} exists and is not an empty directory (--resume continues a run)")
    else:
        kept = {}
    out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["tract", *sys.argv[1:]])
    todo = [s for s in specs if s.trial_id not in kept]
    if kept:
        print(f"resuming: {len(kept)} of {len(specs)} trials finished earlier, {len(todo)} to run")
    try:
        new = run_trials(todo, config, root, out, where, progress=not args.no_progress)
    except SweepInterrupted as stop:
        done = _in_spec_order(specs, kept, stop.rows)
        discard_unfinished(out, done)
        if done:
            write_outputs(done, out, config, command)
        print(f"interrupted: wrote the outputs of the {len(done)} of {len(specs)} trials that finished")
        raise
    rows = _in_spec_order(specs, kept, new)
    paths = write_outputs(rows, out, config, command)
    print(paths["table"].read_text())
    print(
        f"wrote {out / TRIALS}, {paths['table'].name}, {paths['figure'].name} and {len(rows)} trials' files"
    )
    return 0
