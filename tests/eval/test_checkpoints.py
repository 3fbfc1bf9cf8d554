"""Loading a checkpoint checks the world it declares; the env built for it renders its own views."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from eval_standins import random_checkpoints

from tract_core.errors import UsageError
from tract_core.eval.bench import UNTRAINED_NORM
from tract_core.eval.checkpoints import load_policy
from tract_core.eval.protocol import EvalConfig
from tract_core.eval.runner import TrialWorker
from tract_core.policy.checkpoint import save_checkpoint
from tract_core.policy.config import PolicyConfig
from tract_core.policy.model import build_model
from tract_core.world import BENCHMARK, CAMERAS, declaration


def _checkpoint(path: Path, extra: dict, cameras: tuple[str, ...] = CAMERAS) -> Path:
    cfg = PolicyConfig(arch="tract", cameras=cameras, norm=UNTRAINED_NORM)
    return save_checkpoint(path, build_model(cfg), cfg, extra)


def _rewrite_world(path: Path, world: dict | None) -> None:
    doc = json.loads((path / "config.json").read_text())
    doc["extra"].pop("world")
    if world is not None:
        doc["extra"]["world"] = world
    (path / "config.json").write_text(json.dumps(doc))


def test_a_checkpoint_without_a_world_is_a_wipe_v1_one(tmp_path):
    path = random_checkpoints(tmp_path) / "tract"
    _rewrite_world(path, None)  # what the checkpoints trained before the declaration hold
    with pytest.raises(UsageError) as err:
        load_policy(path, device="cpu")
    msg = str(err.value)
    assert f"trained on benchmark wipe-v1, this is {BENCHMARK}" in msg and "\n" not in msg
    assert f"retrain it (tract train --data DIR --arch tract --out {path})" in msg


def test_another_benchmark_or_unknown_cameras_are_refused(tmp_path):
    path = random_checkpoints(tmp_path) / "tract"
    _rewrite_world(path, declaration((), CAMERAS, benchmark="wipe-v9"))
    with pytest.raises(UsageError, match=f"benchmark wipe-v9, this is {BENCHMARK}"):
        load_policy(path, device="cpu")
    top = _checkpoint(tmp_path / "top", {"world": declaration((), ("external", "top"))}, ("external", "top"))
    with pytest.raises(UsageError, match=r"declares cameras \['external', 'top'\]"):
        load_policy(top, device="cpu")


def test_the_env_of_a_two_view_checkpoint_renders_its_two_views(tmp_path):
    views = ("external", "wrist")
    path = _checkpoint(tmp_path / "tract", {"world": declaration(["fixed"], views)}, views)
    loaded = load_policy(path, device="cpu")
    assert loaded.cameras == views
    worker = TrialWorker(EvalConfig(time_limit_s=2.0), tmp_path, tmp_path / "out")
    try:
        env = worker.env(loaded)
        obs, info = env.reset(seed=0, options={"scene": "randomized"})  # a scene it was not trained on
        assert tuple(obs["pixels"]) == views and info["scene"] == "randomized"
        assert env.config.time_limit == 60 and worker.env(loaded) is env
    finally:
        worker.close()
