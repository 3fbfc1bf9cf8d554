"""`tract demos`: bad input exits 2 with one line; a short real run loads with legal phases."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest
from synthetic_demo import make_episode

from tract_core.cli import main
from tract_core.data.demos import _seeds
from tract_core.data.lerobot import LeRobotDataset, LeRobotWriter
from tract_core.task_graph import WIPING_GRAPH
from tract_core.world import BENCHMARK, CAMERAS


@pytest.fixture(autouse=True)
def _restore_argv(monkeypatch) -> None:
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # tract_core.cli.main(argv) rewrites sys.argv


def _demos(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tract_core.cli", "demos", *args], capture_output=True, text=True, timeout=600
    )


def test_negative_episodes_exit_2_with_one_line(tmp_path: Path) -> None:
    r = _demos("--episodes", "-1", "--out", str(tmp_path / "D"))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "--episodes must be at least 1" in r.stderr
    assert not (tmp_path / "D").exists()


@pytest.mark.parametrize(
    ("args", "reason"),
    [
        (["--episodes", "0"], "--episodes must be at least 1"),
        (["--workers", "0"], "--workers must be at least 1"),
        (["--seed", "-3"], "--seed must be non-negative"),
        (["--image-size", "4"], "--image-size must be at least 16"),
        (["--scene", "tilted"], "--scene must be fixed or randomized, got 'tilted'"),
    ],
)
def test_bad_numbers_exit_2_with_one_line(tmp_path: Path, capsys, args: list[str], reason: str) -> None:
    assert main(["demos", "--out", str(tmp_path / "D"), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and reason in err
    assert not (tmp_path / "D").exists()


def test_refuses_a_non_dataset_directory(tmp_path: Path, capsys) -> None:
    (tmp_path / "thesis.tex").write_text("keep me")
    assert main(["demos", "--out", str(tmp_path), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a LeRobot v3.0 dataset" in err
    assert [p.name for p in tmp_path.iterdir()] == ["thesis.tex"]


def _check_dataset(root: Path, n: int, first_seed: int) -> LeRobotDataset:
    ds = LeRobotDataset(root)
    assert len(ds) == n
    assert ds.episodes["seed"].to_list() == list(range(first_seed, first_seed + n))
    for i in range(n):
        phases = ds.episode_frames(i)["phase"].to_list()
        assert WIPING_GRAPH.is_legal_sequence(phases), f"episode {i}: illegal phases"
        assert phases[-1] == 5
    ep = ds.episode(0)
    assert set(ep.images) == set(CAMERAS) and ep.images["wrist"].shape[1:] == (64, 64, 3)
    assert ds.episodes["source"].to_list() == ["scripted"] * n
    return ds


def test_two_expert_episodes_load_with_legal_phases(tmp_path: Path) -> None:
    args = ("--out", str(tmp_path / "D"), "--episodes", "2", "--seed", "1", "--workers", "2")
    r = _demos(*args, "--scene", "randomized")
    assert r.returncode == 0, r.stderr
    assert "success" in r.stdout and "frames" in r.stdout and "randomized scene" in r.stdout
    ds = _check_dataset(tmp_path / "D", 2, first_seed=1)
    assert ds.episodes["scene"].to_list() == ["randomized"] * 2 and ds.scenes == ["randomized"]
    assert ds.episodes["benchmark"].to_list() == [BENCHMARK] * 2 and ds.benchmark == BENCHMARK
    assert set(ds.episodes["data/file_index"]) == {0}  # consolidated
    frames = pl.read_parquet(tmp_path / "D" / "data" / "chunk-000" / "file-000.parquet")
    assert len(frames) == ds.num_frames


@pytest.mark.slow
def test_workers_do_not_change_the_dataset_and_runs_append(tmp_path: Path) -> None:
    for out, workers in (("A", "1"), ("B", "2")):
        assert _demos("--out", str(tmp_path / out), "--episodes", "2", "--workers", workers).returncode == 0
    a, b = (pl.read_parquet(tmp_path / d / "data/chunk-000/file-000.parquet") for d in "AB")
    assert a.equals(b)
    assert _demos("--out", str(tmp_path / "A"), "--episodes", "1", "--seed", "2").returncode == 0
    _check_dataset(tmp_path / "A", 3, first_seed=0)


def _dataset_with_seeds(root: Path, seeds: list[int]) -> Path:
    writer = LeRobotWriter(root)
    for seed in seeds:
        writer.append(make_episode(seed, 12))
    return root


def test_a_rerun_on_held_seeds_is_refused_and_resume_skips_them(tmp_path: Path, capsys) -> None:
    """After an interrupted run a plain rerun would write seeds 0 and 1 again: it is refused instead."""
    root = _dataset_with_seeds(tmp_path / "D", [0, 1, 3])
    assert main(["demos", "--out", str(root), "--episodes", "5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert f"{root} already holds seeds 0..1, 3 of 0..4; pass --resume to run only the missing ones" in err
    assert main(["demos", "--out", str(root), "--episodes", "2", "--resume"]) == 0
    assert "already holds seeds 0..1" in capsys.readouterr().out
    assert LeRobotDataset(root).episodes["seed"].to_list() == [0, 1, 3]  # untouched
    args = argparse.Namespace(out=root, seed=0, episodes=6, resume=True)
    assert _seeds(args) == [2, 4, 5]
