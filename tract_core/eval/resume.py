"""`tract eval --resume`: keep the trials an interrupted sweep finished, run the rest.

Ctrl-C leaves ``trials.parquet`` and ``protocol.json`` with the finished trials
(:class:`tract_core.eval.runner.SweepInterrupted`). A resumed sweep keeps a finished row only if
it is the trial the new command would run: the same benchmark and protocol revision, the same
``EvalConfig`` (time limit, criteria, recording), the same library versions and CPU kernels
(:func:`tract_core.eval.outputs.environment`), a trial id among the new specs (variant, friction,
scene, seed) and the same checkpoint directory. Anything else is refused in one line, so
that one table never mixes two protocols. A trial is the same whichever worker or process runs it
(docs/evaluation.md, "Protocol revisions"), so the merged table equals an uninterrupted one.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import polars as pl

from tract_core.errors import UsageError
from tract_core.eval.checkpoints import checkpoint_dir
from tract_core.eval.outputs import PROTOCOL, TRIALS, environment
from tract_core.eval.protocol import EvalConfig, TrialSpec
from tract_core.world import BENCHMARK, PROTOCOL_REVISION


def _arithmetic(env: dict) -> dict[str, str]:
    """The parts of an environment a resumed table may not mix: library versions and CPU kernels."""
    return {**env.get("versions", {}), "kernels": env.get("kernels")}


def finished_rows(out_dir: Path, specs: list[TrialSpec], config: EvalConfig, root: Path) -> dict[str, dict]:
    """The rows of the earlier sweep in ``out_dir`` that ``specs`` would run again, by trial id."""
    out_dir = Path(out_dir)
    if not (out_dir / TRIALS).is_file() or not (out_dir / PROTOCOL).is_file():
        raise UsageError(f"--resume: {out_dir} holds no {TRIALS} and {PROTOCOL} of an earlier `tract eval`")
    earlier = json.loads((out_dir / PROTOCOL).read_text())
    if (earlier.get("benchmark"), earlier.get("revision")) != (BENCHMARK, PROTOCOL_REVISION):
        raise UsageError(
            f"--resume: {out_dir} ran {earlier.get('benchmark')} revision {earlier.get('revision')}, "
            f"this is {BENCHMARK} revision {PROTOCOL_REVISION}: start a new --out"
        )
    if earlier.get("config") != json.loads(json.dumps(asdict(config))):
        raise UsageError(
            f"--resume: {out_dir} ran another protocol config (--time-limit, --no-record): "
            f"use the earlier command's ({earlier.get('command')})"
        )
    if "environment" in earlier:  # tables written before protocol.json recorded it carry none
        then, now = _arithmetic(earlier["environment"]), _arithmetic(environment())
        differ = [f"{key} {then.get(key)} -> {value}" for key, value in now.items() if then.get(key) != value]
        if differ:
            raise UsageError(
                f"--resume: {out_dir} ran on other arithmetic ({', '.join(differ)}): start a new --out"
            )
    wanted = {s.trial_id: s for s in specs}
    rows = {row["trial_id"]: row for row in pl.read_parquet(out_dir / TRIALS).iter_rows(named=True)}
    extra = sorted(set(rows) - set(wanted))
    if extra:
        raise UsageError(
            f"--resume: {out_dir} holds {len(extra)} trials this command does not run ({extra[0]}, ...): "
            "give the earlier --variants, --friction, --scene and --seed"
        )
    for trial_id, row in rows.items():
        expected = str(checkpoint_dir(root, wanted[trial_id].variant))
        if row["checkpoint"] != expected:
            raise UsageError(
                f"--resume: {trial_id} ran {row['checkpoint']}, this command runs {expected}: "
                "give the earlier --checkpoints"
            )
    return rows
