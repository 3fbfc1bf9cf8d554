"""Checkpoints: ``model.safetensors`` (weights) + ``config.json`` (every hyperparameter and ``extra``).

Loading never unpickles: weights are read only through safetensors, after checking that the file
is one (an 8-byte little-endian header length followed by a JSON header), and the configuration
is plain JSON.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from tract_core.errors import UsageError, read_json_object
from tract_core.policy.config import PolicyConfig
from tract_core.policy.model import TractModel, build_model

WEIGHTS = "model.safetensors"
CONFIG = "config.json"
FORMAT = "tract-policy/1"


def _json_default(x: object) -> object:
    if isinstance(x, np.ndarray | np.generic):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def save_checkpoint(
    directory: str | Path, model: TractModel, cfg: PolicyConfig, extra: dict | None = None
) -> Path:
    """Write ``model.safetensors`` and ``config.json`` (format, policy config, ``extra``) into ``directory``.

    ``extra`` holds what the trainer fitted beside the weights (Manager thresholds, integrator
    parameters, the command that produced the checkpoint), JSON-serialisable (numpy arrays allowed).
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    # one metadata key only: safetensors writes metadata in hash order, which would break byte equality
    save_file(state, str(out / WEIGHTS), metadata={"format": FORMAT})
    doc = {"format": FORMAT, "policy": cfg.to_dict(), "extra": extra or {}}
    (out / CONFIG).write_text(json.dumps(doc, indent=2, default=_json_default) + "\n")
    return out


def _check_safetensors(path: Path) -> None:
    size = path.stat().st_size
    with path.open("rb") as f:
        head = f.read(9)
    if len(head) < 9:
        raise UsageError(f"{path} is not a safetensors file (too short)")
    (n,) = struct.unpack("<Q", head[:8])
    if n + 8 > size or head[8:9] != b"{":
        raise UsageError(f"{path} is not a safetensors file (refusing to load it)")


def load_checkpoint(directory: str | Path) -> tuple[TractModel, PolicyConfig, dict]:
    """Rebuild the model from ``config.json`` and load ``model.safetensors`` strictly: (model, cfg, extra)."""
    src = Path(directory)
    weights, config = src / WEIGHTS, src / CONFIG
    for p in (weights, config):
        if not p.is_file():
            raise UsageError(f"{src} is not a policy checkpoint: {p.name} is missing")
    doc = read_json_object(config)
    if doc.get("format") != FORMAT:
        raise UsageError(f"{config}: unknown checkpoint format {doc.get('format')!r}, expected {FORMAT!r}")
    policy = doc.get("policy")
    if not isinstance(policy, dict):
        raise UsageError(f"{config} holds no policy configuration (expected an object at 'policy')")
    try:
        cfg = PolicyConfig.from_dict(policy)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{config}: invalid policy configuration: {exc}") from exc
    _check_safetensors(weights)
    try:
        state = load_file(str(weights))
    except SafetensorError as exc:
        raise UsageError(f"{weights} is not a readable safetensors file: {exc}") from exc
    model = build_model(cfg)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[1].strip() if "\n" in str(exc) else str(exc)
        raise UsageError(f"{weights} does not match its config ({cfg.arch}): {first}") from exc
    model.eval()
    return model, cfg, doc.get("extra", {})
