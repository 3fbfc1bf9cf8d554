"""Checkpoints round-trip bit for bit and never unpickle."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from policy_helpers import tiny_config

from tract_core.errors import UsageError
from tract_core.policy.checkpoint import load_checkpoint, save_checkpoint
from tract_core.policy.config import ARCHS
from tract_core.policy.model import build_model


@pytest.mark.parametrize("arch", ARCHS)
def test_save_load_round_trips_bit_for_bit(arch: str, tmp_path: Path, toy_data) -> None:
    _, data_cfg = toy_data
    cfg = tiny_config(arch, norm=data_cfg.norm, safety_box=data_cfg.safety_box)
    torch.manual_seed(0)
    model = build_model(cfg)
    extra = {
        "manager": {"advance_threshold": 0.7, "debounce": 3},
        "integrator": {"tau": np.array([0.2, 0.3])},
    }
    save_checkpoint(tmp_path / "a", model, cfg, extra)
    loaded, cfg2, extra2 = load_checkpoint(tmp_path / "a")
    assert cfg2.to_dict() == cfg.to_dict()
    assert extra2 == {"manager": extra["manager"], "integrator": {"tau": [0.2, 0.3]}}
    a, b = model.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
    save_checkpoint(tmp_path / "b", loaded, cfg2, extra2)
    for name in ("model.safetensors", "config.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert not loaded.training


class _Payload:
    """Unpickling this would create a marker file: proof that a loader unpickled."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_refuses_a_pickle_and_never_unpickles_it(tmp_path: Path) -> None:
    cfg = tiny_config("tract")
    save_checkpoint(tmp_path, build_model(cfg), cfg, {})
    marker = tmp_path / "unpickled"
    (tmp_path / "model.safetensors").write_bytes(pickle.dumps({"w": _Payload(marker)}))
    with pytest.raises(UsageError, match="not a safetensors file"):
        load_checkpoint(tmp_path)
    torch.save({"w": torch.zeros(3)}, tmp_path / "model.safetensors")  # a torch zip/pickle checkpoint
    with pytest.raises(UsageError, match="not a safetensors file"):
        load_checkpoint(tmp_path)
    assert not marker.exists()


def test_refuses_broken_or_mismatched_checkpoints(tmp_path: Path) -> None:
    cfg = tiny_config("flat")
    save_checkpoint(tmp_path, build_model(cfg), cfg, {})
    doc = json.loads((tmp_path / "config.json").read_text())
    doc["policy"]["arch"] = "tract"
    (tmp_path / "config.json").write_text(json.dumps(doc))
    with pytest.raises(UsageError, match="does not match its config"):
        load_checkpoint(tmp_path)
    (tmp_path / "model.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all}")
    with pytest.raises(UsageError, match="safetensors"):
        load_checkpoint(tmp_path)
    (tmp_path / "model.safetensors").unlink()
    with pytest.raises(UsageError, match=r"model\.safetensors is missing"):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize(
    ("policy", "words"),
    [
        (None, "holds no policy configuration"),
        ({"arch": "nope"}, "invalid policy configuration: arch must be one of"),
        (
            {"arch": "flat", "widht": 3},
            r"invalid policy configuration: unknown PolicyConfig keys \['widht'\]",
        ),
    ],
)
def test_an_invalid_config_names_the_file_and_what_is_wrong(tmp_path: Path, policy, words) -> None:
    cfg = tiny_config("flat")
    save_checkpoint(tmp_path, build_model(cfg), cfg, {})
    doc = json.loads((tmp_path / "config.json").read_text())
    if policy is None:
        del doc["policy"]
    else:
        doc["policy"] = {**doc["policy"], **policy}
    (tmp_path / "config.json").write_text(json.dumps(doc))
    with pytest.raises(UsageError, match=words) as err:
        load_checkpoint(tmp_path)
    assert str(tmp_path / "config.json") in str(err.value)
