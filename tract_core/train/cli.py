"""`tract train`: the staged curriculum on a LeRobot dataset, resumable, deterministic, torchrun-ready.

    tract train --data DIR --arch {act,act_phase,flat,tract} --out DIR
                [--device auto|cpu|cuda] [--seed S] [--steps-scale F]
                [--policy-config JSON] [--train-config JSON] [--calib-data DIR] [--init-from CKPT]

OUT receives ``model.safetensors`` + ``config.json`` (policy hyperparameters, normalisation stats,
fitted Manager and integrator parameters and the world it was trained in under ``extra``),
``command.txt``, ``metrics.jsonl`` and ``stages/`` (per-stage training state). Re-running the same
command resumes from the last checkpoint; a finished run is left as it is. Under ``torchrun``
(WORLD_SIZE > 1) every rank trains on its shard of each global batch and rank 0 writes.

``--init-from CKPT`` keeps a trained checkpoint's nominal stages (its weights, normalisation and
safety box; the paper freezes them before the Manager is fitted) and trains the Manager stage,
its calibration and the integrator fit after them. Only the Manager's fields of PolicyConfig
(``MANAGER_FIELDS``) may differ from the checkpoint's.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import sys
from pathlib import Path

import numpy as np
import torch

from tract_core.errors import UsageError, read_json_object
from tract_core.policy.checkpoint import load_checkpoint, save_checkpoint
from tract_core.policy.config import ARCHS, MANAGER_FIELDS, PolicyConfig
from tract_core.policy.model import TractModel, build_model
from tract_core.policy.norm import fit_safety_box
from tract_core.train.config import TrainConfig, default_train_config, override
from tract_core.train.distributed import DistContext, barrier, init_distributed, shutdown
from tract_core.train.loading import load_demonstrations
from tract_core.train.pipeline import MetricsLog, RunContext, keep_nominal_stages, run_pipeline
from tract_core.train.stats import NormStats
from tract_core.train.windows import WindowDataset

RUN_FILE = "run.json"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, type=Path, help="LeRobot v3.0 dataset (tract demos)")
    parser.add_argument("--arch", required=True, help=f"one of {', '.join(ARCHS)}")
    parser.add_argument("--out", required=True, type=Path, help="checkpoint directory (resumed if it exists)")
    parser.add_argument("--device", default="auto", help="auto (CUDA when present), cpu or cuda")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps-scale", type=float, default=1.0, help="multiplies every stage's steps")
    parser.add_argument("--policy-config", type=Path, help="JSON file of PolicyConfig field overrides")
    parser.add_argument(
        "--train-config", type=Path, help='JSON file of TrainConfig overrides; "stages" merge by name'
    )
    parser.add_argument(
        "--calib-data",
        type=Path,
        help="held-out demonstrations to calibrate the Manager on (default: the training data, as the paper)",
    )
    parser.add_argument(
        "--init-from",
        type=Path,
        help="trained checkpoint of the same arch whose nominal stages are kept (refits the Manager)",
    )
    parser.add_argument(
        "--threads", type=int, default=0, help="CPU threads of PyTorch (0: its default; 1 wins on a busy box)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _read_json(path: Path | None) -> dict:
    if path is None:
        return {}
    if not path.is_file():
        raise UsageError(f"config file {path} does not exist")
    return read_json_object(path)


def _identity(args: argparse.Namespace, policy: PolicyConfig, train: TrainConfig) -> dict:
    """What makes two invocations the same run (JSON-normalised, so it compares with run.json)."""
    identity = {
        "arch": args.arch,
        "data": str(args.data.resolve()),
        "seed": args.seed,
        "steps_scale": args.steps_scale,
        "calib_data": str(args.calib_data.resolve()) if args.calib_data else None,
        "policy": policy.to_dict(),
        "train": train.to_dict(),
    }
    if args.init_from is not None:
        identity["init_from"] = str(args.init_from.resolve())
    return json.loads(json.dumps(identity))


def _first_stale_stage(out: Path, recorded: dict, identity: dict) -> int | None:
    """Of a run whose identity differs at most in ``train``: the index of the first stage to
    retrain, i.e. the first whose schedule changed or, in a finished run, whose
    ``OUT/stages/<name>`` was removed. None: nothing to retrain (an unfinished run simply resumes),
    or a different run (anything else in ``train`` changed, or the list of stages)."""
    old, new = dict(recorded.get("train", {})), dict(identity["train"])
    old_stages, new_stages = old.pop("stages", []), new.pop("stages")
    if old != new or [s["name"] for s in old_stages] != [s["name"] for s in new_stages]:
        return None
    finished = bool(recorded.get("finished"))
    for i, (a, b) in enumerate(zip(old_stages, new_stages, strict=True)):
        if a != b or (finished and not (out / "stages" / b["name"]).is_dir()):
            return i
    return None


def _check_out(out: Path, identity: dict) -> bool:
    """True when OUT already holds this run finished; refuses OUT holding anything else.

    When only the schedules of some stages changed (say a longer Manager stage), or a stage's
    directory was removed (``rm -r OUT/stages/manager`` refits the Manager), the stages before the
    first such one are kept: with the same seed they are what a fresh run would train. That stage,
    every later one and the calibration are discarded and retrained. When only ``--calib-data``
    changed, every stage is kept and only the calibration is redone.
    """
    run_file = out / RUN_FILE
    if run_file.is_file():
        recorded = json.loads(run_file.read_text())
        diff = sorted(k for k in identity if recorded.get(k) != identity[k])
        if diff == ["calib_data"]:
            (out / "stages" / "calibration.json").unlink(missing_ok=True)
            print("tract train: keeping every stage; recalibrating the Manager", file=sys.stderr)
            return False
        first = _first_stale_stage(out, recorded, identity) if diff in ([], ["train"]) else None
        if first is not None:
            stages = [s["name"] for s in identity["train"]["stages"]]
            for name in stages[first:]:
                shutil.rmtree(out / "stages" / name, ignore_errors=True)
            (out / "stages" / "calibration.json").unlink(missing_ok=True)
            print(
                f"tract train: keeping stages {', '.join(stages[:first]) or 'none'}; "
                f"retraining {', '.join(stages[first:])}",
                file=sys.stderr,
            )
            return False
        if diff:
            raise UsageError(
                f"{out} holds a different training run ({', '.join(diff)} differ); use a new --out"
            )
        return bool(recorded.get("finished"))
    if out.exists() and any(out.iterdir()):
        raise UsageError(f"{out} exists and is not a tract training run; use a new --out")
    return False


def run(args: argparse.Namespace) -> int:
    if args.arch not in ARCHS:
        raise UsageError(f"unknown arch {args.arch!r}; choose one of {', '.join(ARCHS)}")
    if not args.steps_scale > 0:
        raise UsageError("--steps-scale must be positive")
    if not args.data.exists():
        raise UsageError(f"dataset {args.data} does not exist")
    if args.threads < 0:
        raise UsageError("--threads must be >= 0")
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        train_cfg = override(
            default_train_config(args.arch, args.seed, args.steps_scale), _read_json(args.train_config)
        )
    except (TypeError, ValueError) as exc:
        raise UsageError(f"bad --train-config: {exc}") from exc
    dist = init_distributed(args.device)
    try:
        return _train(args, train_cfg, dist)
    finally:
        shutdown(dist)


def _init_source(args: argparse.Namespace) -> tuple[TractModel, dict] | None:
    """The --init-from checkpoint (model, its training summaries), checked against --arch."""
    if args.init_from is None:
        return None
    model, cfg, extra = load_checkpoint(args.init_from)
    if cfg.arch != args.arch:
        raise UsageError(f"--init-from {args.init_from} is a {cfg.arch} checkpoint, not {args.arch}")
    summaries = extra.get("training", {}).get("stages")
    if not summaries:
        raise UsageError(f"--init-from {args.init_from} records no training stages")
    return model, summaries


def _policy_config(
    args: argparse.Namespace, train_cfg: TrainConfig, data: WindowDataset, source: TractModel | None
) -> PolicyConfig:
    """From the data and --policy-config, or (--init-from) the checkpoint's nominal fields."""
    overrides = _read_json(args.policy_config)
    if source is None:
        fields = {
            "arch": args.arch,
            "horizon": train_cfg.window.horizon,
            "exec_len": train_cfg.window.history,
            "cameras": train_cfg.window.cameras,
            "image_size": int(data.episodes[0].images.shape[-1]),
            **overrides,
            "norm": data.stats.to_dict(),
            "safety_box": fit_safety_box(np.concatenate([e.raw_action for e in data.episodes])),
        }
        return PolicyConfig.from_dict(fields)
    kept = source.cfg.to_dict()
    defaults = PolicyConfig().to_dict()
    fields = {**kept, **{k: defaults[k] for k in MANAGER_FIELDS}, **overrides}
    changed = sorted(k for k in kept if k not in MANAGER_FIELDS and fields[k] != kept[k])
    if changed:
        raise ValueError(f"--init-from keeps the nominal stages, so {', '.join(changed)} cannot change")
    return PolicyConfig.from_dict(fields)


def _train(args: argparse.Namespace, train_cfg: TrainConfig, dist: DistContext) -> int:
    progress = not args.no_progress and dist.main
    source = _init_source(args)
    stats = NormStats.from_dict(source[0].cfg.norm) if source else None
    data, world = load_demonstrations(args.data, train_cfg.window, progress=progress, stats=stats)
    calib = None
    if args.calib_data is not None:
        calib, _ = load_demonstrations(args.calib_data, train_cfg.window, progress=progress, stats=data.stats)
    try:
        policy_cfg = _policy_config(args, train_cfg, data, source[0] if source else None)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"bad policy configuration: {exc}") from exc
    window = train_cfg.window
    if (policy_cfg.horizon, policy_cfg.exec_len, policy_cfg.cameras) != (
        window.horizon,
        window.history,
        window.cameras,
    ):
        raise UsageError("set horizon, exec_len and cameras through --train-config's window")

    out: Path = args.out
    identity = _identity(args, policy_cfg, train_cfg)
    finished = _check_out(out, identity)
    barrier(dist)
    if finished:
        if dist.main:
            print(f"tract train: {out} is already trained", file=sys.stderr)
        return 0
    if dist.main:
        out.mkdir(parents=True, exist_ok=True)
        (out / RUN_FILE).write_text(json.dumps({**identity, "finished": False}, indent=2))
    barrier(dist)

    torch.manual_seed(args.seed)
    model = build_model(policy_cfg).to(dist.device)
    ctx = RunContext(
        out=out, dist=dist, metrics=MetricsLog(out / "metrics.jsonl", dist.main), progress=progress
    )
    if source is not None:
        keep_nominal_stages(model, source[0], train_cfg, source[1], ctx)
    extra = run_pipeline(model, data, train_cfg, ctx, calib)
    if dist.main:
        command = shlex.join(["tract", *sys.argv[1:]])
        if dist.world > 1:
            command = f"torchrun --nproc_per_node {dist.world} -m tract_core.cli {shlex.join(sys.argv[1:])}"
        extra["command"] = command
        extra["world"] = world
        save_checkpoint(out, model, policy_cfg, extra)
        (out / "command.txt").write_text(command + "\n")
        (out / RUN_FILE).write_text(json.dumps({**identity, "finished": True}, indent=2))
    barrier(dist)
    return 0
