"""Resumable per-stage training state: weights and optimizer state in safetensors, the rest in JSON.

``DIR/<stage>/weights.safetensors`` (model), ``DIR/<stage>/optim.safetensors`` (every optimizer
state tensor, keyed ``<param index>/<name>``) and ``DIR/<stage>/state.json`` (step, done flag, the
stage's wall seconds so far, param groups and non-tensor optimizer state). Nothing is pickled, so
loading never executes code.
Each file is written to a temporary name and renamed, so a run killed mid-write keeps the previous
state intact.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

WEIGHTS, OPTIM, STATE = "weights.safetensors", "optim.safetensors", "state.json"


def model_tensors(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The state dict with every tensor detached, contiguous, on CPU and unshared (safetensors' rule)."""
    return {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}


def save_stage_state(
    dir: Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    step: int,
    done: bool,
    seconds: float | None,
) -> None:
    """``seconds``: wall time the stage has trained so far, over every run that resumed it (None:
    unknown, a run before the state kept it)."""
    dir.mkdir(parents=True, exist_ok=True)
    opt = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, float | int]] = {}
    for idx, entry in opt["state"].items():
        for name, value in entry.items():
            if torch.is_tensor(value):
                tensors[f"{idx}/{name}"] = value.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(idx), {})[name] = value
    save_file(model_tensors(model), dir / f"{WEIGHTS}.tmp")
    save_file(tensors, dir / f"{OPTIM}.tmp")
    meta = {
        "step": step,
        "done": done,
        "seconds": seconds,
        "param_groups": opt["param_groups"],
        "scalars": scalars,
    }
    (dir / f"{STATE}.tmp").write_text(json.dumps(meta))
    for name in (WEIGHTS, OPTIM, STATE):
        os.replace(dir / f"{name}.tmp", dir / name)


def read_stage_meta(dir: Path) -> dict | None:
    """``state.json`` of a stage (step, done, seconds), or None when the stage never checkpointed."""
    path = dir / STATE
    return json.loads(path.read_text()) if path.is_file() else None


def load_stage_weights(dir: Path, model: torch.nn.Module) -> None:
    device = next(model.parameters()).device
    model.load_state_dict({k: v.to(device) for k, v in load_file(dir / WEIGHTS).items()})


def load_stage_state(dir: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer) -> int:
    """Restore weights and optimizer state; returns the number of steps already taken."""
    meta = read_stage_meta(dir)
    if meta is None:
        raise FileNotFoundError(f"no training state in {dir}")
    load_stage_weights(dir, model)
    state: dict[int, dict] = {}
    for key, value in load_file(dir / OPTIM).items():
        idx, name = key.split("/", 1)
        state.setdefault(int(idx), {})[name] = value
    for idx, entry in meta["scalars"].items():
        state.setdefault(int(idx), {}).update(entry)
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    return int(meta["step"])
