"""`tract audit` replays a routed checkpoint over a LeRobot dataset; its counts match the labels."""

from __future__ import annotations

import json

import numpy as np
import pytest
from eval_standins import random_checkpoints

from tract_core.cli import main
from tract_core.data.episode import Episode
from tract_core.data.lerobot import LeRobotWriter
from tract_core.eval.audit import PAPER, boundary_targets, format_audit
from tract_core.task_graph import WIPING_GRAPH
from tract_core.world import BENCHMARK, CAMERAS

H = 30
RUNS = ((0, 20), (1, 15), (2, 25), (3, 40), (4, 10), (2, 8), (3, 12), (4, 6), (5, 24))  # one re-wipe


def _episode(seed: int) -> Episode:
    rng = np.random.default_rng(seed)
    phase = np.concatenate([np.full(n, p) for p, n in RUNS]).astype(np.int64)
    T = len(phase)
    img = rng.integers(0, 255, (T, 64, 64, 3), dtype=np.uint8)
    state = np.tile([0.5, 0.0, 0.2, 0, 0, 0, 0, 0, 0, 0, 0, 2.0, 0.04], (T, 1)).astype(np.float32)
    action = np.tile([0.5, 0.0, 0.2, 0, 0, 0, 0.5], (T, 1)).astype(np.float32)
    return Episode(
        images={c: np.roll(img, v, axis=2) for v, c in enumerate(CAMERAS)},
        state=state,
        action=action,
        phase=phase,
        meta={
            "seed": seed,
            "friction": {"condition": "nominal"},
            "source": "scripted",
            "benchmark": BENCHMARK,
            "scene": "fixed",
            "success": True,
            "wipe_completion": 100.0,
        },
    )


def _crossings_by_hand(phase: np.ndarray) -> int:
    """k* < H: within the next H frames the label goes c, c, ..., n(c) before anything else."""
    count = 0
    for t, c in enumerate(phase):
        if WIPING_GRAPH.is_terminal(int(c)):
            continue
        n = WIPING_GRAPH.successor(int(c))
        for label in phase[t : t + H]:
            if label == n:
                count += 1
                break
            if label != c:
                break
    return count


def test_boundary_targets_match_the_labels():
    phase = _episode(0).phase
    k = boundary_targets(phase, H, WIPING_GRAPH)
    assert int((k < H).sum()) == _crossings_by_hand(phase)
    start_p1 = RUNS[0][1]
    assert k[start_p1 - 5] == 5 and k[start_p1 - 31] == H  # 5 frames before P1 starts; beyond the horizon
    p4_end = sum(n for _, n in RUNS[:5])  # P4 -> P2 is a rework: never a boundary
    assert k[p4_end - 1] == H


def test_audit_cli(tmp_path, capsys):
    data = tmp_path / "demos"
    writer = LeRobotWriter(data)
    for seed in (0, 1):
        writer.append(_episode(seed))
    root = random_checkpoints(tmp_path / "ckpt")
    out = tmp_path / "audit.json"
    assert (
        main(
            [
                "audit",
                "--checkpoint",
                str(root / "tract"),
                "--data",
                str(data),
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    r = json.loads(out.read_text())
    phase = _episode(0).phase
    assert r["episodes"] == 2 and r["samples"] == 2 * len(phase)
    assert r["crossing_chunks"] == 2 * _crossings_by_hand(phase)
    assert r["monotone_pct"] == 100.0  # γ is a cumulative sum: monotone whatever the weights
    assert r["illegal_transitions"] == 0  # the chronological Manager only takes legal edges
    assert r["paper"] == PAPER
    assert 0.0 <= r["raw_accuracy_pct"] <= 100.0 and 0.0 <= r["manager_accuracy_pct"] <= 100.0
    assert len(r["per_episode"]) == 2
    printed = capsys.readouterr().out
    assert "7,105 of 66,173 = 10.74%" in printed and "83.83% -> 91.83%" in printed
    assert format_audit(r).splitlines()[0].startswith("metric")


def test_audit_refuses_an_unrouted_checkpoint(tmp_path):
    data = tmp_path / "demos"
    LeRobotWriter(data).append(_episode(0))
    root = random_checkpoints(tmp_path / "ckpt", archs=("flat",))
    assert (
        main(
            [
                "audit",
                "--checkpoint",
                str(root / "flat"),
                "--data",
                str(data),
                "--no-progress",
                "--out",
                str(tmp_path / "a.json"),
            ]
        )
        == 2
    )


@pytest.mark.parametrize("bad", [["--workers", "0"], ["--episodes", "0"]])
def test_audit_bad_args(tmp_path, bad):
    assert main(["audit", "--checkpoint", str(tmp_path), "--data", str(tmp_path), *bad]) == 2


def test_audit_refuses_a_dataset_without_the_checkpoints_cameras(tmp_path, capsys):
    ep = _episode(0)
    data = tmp_path / "demos"
    LeRobotWriter(data).append(
        Episode(
            images={"external": ep.images["external"]},
            state=ep.state,
            action=ep.action,
            phase=ep.phase,
            meta=ep.meta,
        )
    )
    root = random_checkpoints(tmp_path / "ckpt")
    args = ["audit", "--checkpoint", str(root / "tract"), "--data", str(data), "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "a.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "overhead" in err and "wrist" in err
    assert not (tmp_path / "a.json").exists()
