"""kill -9 at arbitrary moments of appends and consolidations never loses a finished episode."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from synthetic_demo import make_episode

from tract_core.data.lerobot import LeRobotDataset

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
