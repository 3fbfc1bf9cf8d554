"""Commit protocol: commit, rollback, roll-forward on lock; kill -9 never loses a finished episode."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from synthetic_demo import make_episode

from tract_core.data.lerobot import LeRobotDataset
from tract_core.data.transaction import TRACT_DIR, locked, transaction


def _tree(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): p.read_text()
        for p in root.rglob("*")
        if p.is_file() and TRACT_DIR not in p.parts
    }


def test_commit_replaces_adds_and_deletes_files(tmp_path: Path) -> None:
    (tmp_path / "old").mkdir()
    (tmp_path / "old/a.txt").write_text("a")
    (tmp_path / "keep.txt").write_text("v1")
    with transaction(tmp_path) as tx:
        tx.stage("keep.txt").write_text("v2")
        tx.stage("new/b.txt").write_text("b")
        tx.deletes += ["old/a.txt", "keep.txt"]  # a file that is also written is kept
        assert _tree(tmp_path) == {"old/a.txt": "a", "keep.txt": "v1"}  # nothing visible before commit
        tx.commit()
    assert _tree(tmp_path) == {"keep.txt": "v2", "new/b.txt": "b"}
    assert not (tmp_path / "old").exists()  # emptied directories go too
    assert os.listdir(tmp_path / TRACT_DIR / "staging") == []
    assert not (tmp_path / TRACT_DIR / "journal.json").exists()


def test_a_failed_transaction_changes_nothing(tmp_path: Path) -> None:
    (tmp_path / "a.txt").write_text("a")
    with pytest.raises(ValueError, match="boom"), transaction(tmp_path) as tx:
        tx.stage("a.txt").write_text("half-written")
        tx.deletes.append("a.txt")
        raise ValueError("boom")
    assert _tree(tmp_path) == {"a.txt": "a"}
    assert os.listdir(tmp_path / TRACT_DIR / "staging") == []


def test_lock_rolls_a_committed_journal_forward_and_drops_uncommitted_files(tmp_path: Path) -> None:
    """The state after a crash inside step 4: one move done, one pending, a delete pending."""
    staging = tmp_path / TRACT_DIR / "staging"
    (staging / "committed").mkdir(parents=True)
    (staging / "uncommitted").mkdir()
    (staging / "committed/000001.txt").write_text("c")
    (staging / "uncommitted/000000.txt").write_text("never committed")
    (tmp_path / "a.txt").write_text("moved before the crash")
    (tmp_path / "obsolete.txt").write_text("x")
    journal = {
        "moves": [
            [f"{TRACT_DIR}/staging/committed/000000.txt", "a.txt"],
            [f"{TRACT_DIR}/staging/committed/000001.txt", "sub/c.txt"],
        ],
        "deletes": ["obsolete.txt"],
    }
    (tmp_path / TRACT_DIR / "journal.json").write_text(json.dumps(journal))
    with locked(tmp_path):
        assert _tree(tmp_path) == {"a.txt": "moved before the crash", "sub/c.txt": "c"}
    assert not (tmp_path / TRACT_DIR / "journal.json").exists()
    assert not staging.exists()


HERE = Path(__file__).parent
WRITER = """
import sys
sys.path.insert(0, {here!r})
from synthetic_demo import make_episode
from tract_core.data.lerobot import LeRobotWriter
writer = LeRobotWriter({root!r})
for seed in range({start}, 10_000):
    writer.append(make_episode(seed, 20 + seed % 7))
    print(seed, flush=True)
    if seed % 3 == 2:
        writer.consolidate()
"""


def _kill_after(root: Path, start: int, finished: int, delay: float) -> list[int]:
    """Run the writer, kill -9 it ``delay`` s after its ``finished``-th reported episode."""
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER.format(here=str(HERE), root=str(root), start=start)],
        stdout=subprocess.PIPE,
        text=True,
    )
    done = [int(proc.stdout.readline()) for _ in range(finished)]
    time.sleep(delay)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done += [int(line) for line in proc.stdout.read().split()]
    return done


def test_kill_9_keeps_every_finished_episode(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    finished: list[int] = []
    rng = np.random.default_rng(0)
    for _ in range(3):  # kill at different moments: mid-encode, mid-commit, mid-consolidate
        start = finished[-1] + 1 if finished else 0
        finished += _kill_after(root, start, finished=2, delay=float(rng.uniform(0.0, 0.4)))
        ds = LeRobotDataset(root)
        seeds = [e["seed"] for e in ds.episodes.to_dicts()]
        # every reported episode is there, in order; at most the one in flight was added besides
        assert seeds[: len(finished)] == finished and len(seeds) - len(finished) in (0, 1)
        finished = seeds
        assert ds.frames["index"].to_list() == list(range(ds.num_frames))
        for i in (0, len(ds) - 1):
            got, want = ds.episode(i), make_episode(seeds[i], 20 + seeds[i] % 7)
            np.testing.assert_array_equal(got.state, want.state)
            assert got.images["wrist"].shape == want.images["wrist"].shape
        assert not (root / ".tract" / "journal.json").exists()
        assert not (root / ".tract" / "staging").exists()
    on_disk = {p.relative_to(root) for p in (root / "data").rglob("*.parquet")}
    assert on_disk == {p.relative_to(root) for p in LeRobotDataset(root).data_files()}
