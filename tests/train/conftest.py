"""Fixtures of the training tests: a tiny LeRobot dataset, tiny configs, and a CLI runner."""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch
from synthetic_episodes import synthetic_episode, wiping_phases

from tract_core.cli import main
from tract_core.policy.losses import ARCH_STAGES, StageSpec
from tract_core.world import BENCHMARK, SCENES

TINY_POLICY = {
    "d_model": 32,
    "n_heads": 2,
    "ffn_dim": 64,
    "enc_layers": 1,
    "dec_layers": 1,
    "cnn_channels": [8, 8],
    "head_hidden": 32,
    "latent_dim": 8,
    "vae_layers": 1,
    "manager_dim": 16,
    "prev_emb_dim": 4,
    "rework_evidence": "ink",  # the path with the most Manager terms (the ink reader's dense target)
    "dropout": 0.0,
}
TINY_TRAIN = {
    "stages": {
        "N0": {"steps": 40, "batch_size": 8, "lr": 2e-3},
        "N1": {"steps": 20, "batch_size": 4, "seq_len": 3, "lr": 1e-3},
        "N2": {"steps": 20, "batch_size": 4, "seq_len": 3, "lr": 1e-3},
        "N3": {"steps": 20, "batch_size": 4, "seq_len": 3, "lr": 1e-3},
        "manager": {"steps": 40, "batch_size": 4, "seq_len": 2, "lr": 3e-3},
    },
    "log_every": 1,
    "ckpt_every": 6,
    "shift_pixels": 1,  # of 16 px, as the default 4 is of 64
    "window": {"horizon": 8, "history": 3, "lag_max": 3},
    "rework_fit": {"steps": 50},
    "calibration": {
        "advance_threshold": [0.3, 0.5, 0.7],
        "advance_debounce": [1, 2, 3],
        "rework_threshold": [0.5],
        "rework_debounce": [1, 3],
        "require_raw_agreement": [False],
    },
}


@contextmanager
def one_thread():
    """One intra-op thread: on the shared, oversubscribed 2-core box OpenMP spinning is ruinous."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


@pytest.fixture(autouse=True)
def _one_thread():
    with one_thread():
        yield


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """Two synthetic 16-px demonstrations (one with a P4 -> P2 re-wipe, one scene each) in a LeRobot
    v3.0 dataset."""
    from tract_core.data.lerobot import LeRobotWriter

    root = tmp_path_factory.mktemp("data") / "tiny"
    writer = LeRobotWriter(root)
    for seed in range(2):
        ep = synthetic_episode(wiping_phases(rework=seed == 1), image_size=16, seed=seed)
        ep.meta |= {"source": "scripted", "benchmark": BENCHMARK, "scene": SCENES[seed]}
        writer.append(ep)
    return root


@pytest.fixture(scope="session")
def tiny_configs(tmp_path_factory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("configs")
    (d / "policy.json").write_text(json.dumps(TINY_POLICY))
    (d / "train.json").write_text(json.dumps(TINY_TRAIN))
    return d / "policy.json", d / "train.json"


def train_argv(data: Path, arch: str, out: Path, configs: tuple[Path, Path], seed: int = 0) -> list[str]:
    policy, train = configs
    return [
        "train",
        "--data", str(data),
        "--arch", arch,
        "--out", str(out),
        "--device", "cpu",
        "--seed", str(seed),
        "--policy-config", str(policy),
        "--train-config", str(train),
        "--no-progress",
    ]  # fmt: skip


def run_cli(argv: list[str]) -> int:
    saved = sys.argv
    try:
        with one_thread():
            return main(argv)
    finally:
        sys.argv = saved


def read_metrics(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


NOT_LOSSES = {"stage", "step", "split", "lr", "gate_mix", "grad_norm"}


def assert_every_term_decreases(logs: list[dict], arch: str) -> None:
    """Each term on the fixed evaluation batch, before its first stage vs after its last stage.

    The per-step training values are single-batch noise; the evaluation rows (split "eval", logged
    at each stage's start and end on the same windows) compare like for like.
    """
    stages = list(ARCH_STAGES[arch])
    assert list(dict.fromkeys(r["stage"] for r in logs)) == stages
    for stage in stages:
        steps = [r["step"] for r in logs if r["split"] == "train" and r["stage"] == stage]
        assert steps == list(range(1, len(steps) + 1))
    evals = {(r["stage"], r["step"] > 0): r for r in logs if r["split"] == "eval"}
    assert len(evals) == 2 * len(stages)
    spans: dict[str, list[str]] = {}
    for stage in stages:
        for term in set(evals[stage, False]) - NOT_LOSSES - {"total"}:
            spans.setdefault(term, []).append(stage)
    evidence = TINY_POLICY["rework_evidence"]
    assert set(spans) == set().union(*(StageSpec.preset(s, arch, 1.0, evidence).weights for s in stages))
    for term, where in spans.items():
        first, last = evals[where[0], False][term], evals[where[-1], True][term]
        if term == "safe" and first == 0.0:
            # at init every decoded attractor sits inside the box (the hinge is 0 and cannot fall);
            # learning to reach the board may cross the 5 mm floor margin a little
            assert last < 0.05, f"{arch} safe rose to {last:.4f} (normalised units)"
            continue
        if where[0] != stages[0] and term == "chunk7d":
            # refinement keeps N0's action terms, and chunk-7D is their 7-D union: on the toy data
            # N0 has already brought it to its floor, so refinement must hold it there, not beat it
            assert last < 1.01 * first, f"{arch} chunk7d ({where[0]}..{where[-1]}): {first:.4f} -> {last:.4f}"
            continue
        assert last < first, f"{arch} {term} ({where[0]}..{where[-1]}): {first:.4f} -> {last:.4f}"
    for stage in ("N0", "manager"):
        if stage in stages:
            assert evals[stage, True]["total"] < evals[stage, False]["total"]
