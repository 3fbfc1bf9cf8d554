"""LeRobot v3.0 writer/reader: round trip, plain-polars access, append, delete, consolidate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from synthetic_demo import VIDEO_MAE, make_episode

from tract_core.data.lerobot import DatasetConfig, LeRobotDataset, LeRobotWriter, rework_count
from tract_core.errors import UsageError
from tract_core.spaces import ACTION_NAMES, STATE_NAMES
from tract_core.world import BENCHMARK, LEGACY_BENCHMARK, SCENES

LENGTHS = (40, 55, 31)


@pytest.fixture
def dataset(tmp_path: Path) -> tuple[Path, list]:
    eps = [make_episode(seed, T) for seed, T in enumerate(LENGTHS)]
    writer = LeRobotWriter(tmp_path / "ds")
    for ep in eps:
        writer.append(ep)
    return tmp_path / "ds", eps


def _assert_same(got, want) -> None:
    np.testing.assert_array_equal(got.state, want.state)
    np.testing.assert_array_equal(got.action, want.action)
    np.testing.assert_array_equal(got.phase, want.phase)
    assert got.task == want.task and got.meta == want.meta
    for cam, frames in want.images.items():
        assert got.images[cam].shape == frames.shape and got.images[cam].dtype == np.uint8
        assert np.abs(got.images[cam].astype(int) - frames).mean() < VIDEO_MAE


def _referenced_files(root: Path, ds: LeRobotDataset) -> set[Path]:
    out = set(ds.data_files())
    for row in ds.episodes.to_dicts():
        for cam in ds.cameras:
            key = f"observation.images.{cam}"
            out.add(
                root
                / ds.info["video_path"].format(
                    video_key=key,
                    chunk_index=row[f"videos/{key}/chunk_index"],
                    file_index=row[f"videos/{key}/file_index"],
                )
            )
    return out


def _assert_no_stray_files(root: Path) -> None:
    ds = LeRobotDataset(root)
    on_disk = {p for d in ("data", "videos") for p in (root / d).rglob("*") if p.is_file()}
    assert on_disk == _referenced_files(root, ds)
    assert not (root / ".tract" / "journal.json").exists()


def test_round_trip(dataset) -> None:
    root, eps = dataset
    ds = LeRobotDataset(root)
    assert len(ds) == 3 and ds.num_frames == sum(LENGTHS)
    for i, ep in enumerate(eps):
        _assert_same(ds.episode(i), ep)


def test_info_and_features(dataset) -> None:
    root, _ = dataset
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30 and info["robot_type"] == "franka_panda"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, sum(LENGTHS), 1)
    assert (info["chunks_size"], info["data_files_size_in_mb"], info["video_files_size_in_mb"]) == (
        1000,
        100,
        200,
    )
    assert info["splits"] == {"train": "0:3"}
    assert info["tract"] == {"benchmark": BENCHMARK}
    f = info["features"]
    assert f["observation.state"]["names"] == list(STATE_NAMES) and f["observation.state"]["shape"] == [13]
    assert f["action"]["names"] == list(ACTION_NAMES) and f["action"]["shape"] == [7]
    cam = f["observation.images.wrist"]
    assert cam["dtype"] == "video" and cam["shape"] == [64, 64, 3] and cam["info"]["video.codec"] == "vp9"
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index", "phase"):
        assert f[key]["shape"] == [1]


def test_frames_columns_dtypes_and_boundaries(dataset) -> None:
    root, eps = dataset
    frames = pl.read_parquet(root / "data/chunk-*/*.parquet").sort("index")  # plain polars
    assert frames.schema["timestamp"] == pl.Float32
    for key in ("frame_index", "episode_index", "index", "task_index", "phase"):
        assert frames.schema[key] == pl.Int64
    assert frames.schema["observation.state"] == pl.Array(pl.Float32, 13)
    assert frames.schema["action"] == pl.Array(pl.Float32, 7)
    assert frames["index"].to_list() == list(range(sum(LENGTHS)))
    episodes = pl.read_parquet(root / "meta/episodes/chunk-000/file-000.parquet")
    for row, ep in zip(episodes.to_dicts(), eps, strict=True):
        part = frames.filter(pl.col("episode_index") == row["episode_index"])
        assert (row["dataset_from_index"], row["dataset_to_index"]) == (
            part["index"].min(),
            part["index"].max() + 1,
        )
        assert row["length"] == len(ep) == len(part)
        assert part["frame_index"].to_list() == list(range(len(ep)))
        np.testing.assert_allclose(part["timestamp"].to_numpy(), np.arange(len(ep)) / 30, atol=1e-6)
        assert part["friction.board_mu"].unique().to_list() == [
            pytest.approx(ep.meta["friction"]["board_mu"])
        ]
        assert part["friction.condition"].unique().to_list() == ["perturbed"]
        assert part["source"].unique().to_list() == ["scripted"]
        assert row["seed"] == ep.meta["seed"] and row["success"] == ep.meta["success"]
        assert row["rework_count"] == rework_count(ep.phase) == 1
        assert row["phase_sequence"] == [0, 1, 2, 3, 4, 2, 3, 4, 5]
        assert json.loads(row["friction"]) == ep.meta["friction"]
        assert (row["benchmark"], row["scene"]) == (BENCHMARK, ep.meta["scene"])
        v = "videos/observation.images.external/"
        assert row[v + "to_timestamp"] - row[v + "from_timestamp"] == pytest.approx(len(ep) / 30)
    tasks = pl.read_parquet(root / "meta/tasks.parquet")
    assert tasks.to_dicts() == [{"task_index": 0, "task": eps[0].task}]


def test_tasks_parquet_has_lerobot_pandas_index(dataset) -> None:
    pd = pytest.importorskip("pandas")
    root, eps = dataset
    tasks = pd.read_parquet(root / "meta/tasks.parquet")
    assert tasks.index.name == "task" and tasks.loc[eps[0].task, "task_index"] == 0


def test_stats_pool_every_frame(dataset) -> None:
    root, eps = dataset
    stats = json.loads((root / "meta/stats.json").read_text())
    state = np.concatenate([e.state for e in eps]).astype(np.float64)
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(stats["observation.state"]["std"], state.std(0), rtol=1e-6)
    np.testing.assert_allclose(stats["observation.state"]["min"], state.min(0))
    np.testing.assert_allclose(stats["observation.state"]["max"], state.max(0))
    assert stats["observation.state"]["count"] == [sum(LENGTHS)]
    pixels = np.concatenate([e.images["wrist"] for e in eps]).reshape(-1, 3) / 255.0
    img = stats["observation.images.wrist"]
    assert np.array(img["mean"]).shape == (3, 1, 1)
    np.testing.assert_allclose(np.ravel(img["mean"]), pixels.mean(0), rtol=1e-9)
    np.testing.assert_allclose(np.ravel(img["std"]), pixels.std(0), rtol=1e-9)
    index = np.arange(sum(LENGTHS))
    assert stats["index"]["max"] == [index.max()] and stats["index"]["mean"] == [pytest.approx(index.mean())]


def test_append_across_writers_and_tasks(dataset) -> None:
    root, eps = dataset
    extra = make_episode(7, 20, source="teleop", task="wipe again")
    assert LeRobotWriter(root).append(extra) == 3
    ds = LeRobotDataset(root)
    assert len(ds) == 4 and ds.info["total_tasks"] == 2
    _assert_same(ds.episode(3), extra)
    _assert_same(ds.episode(0), eps[0])
    assert ds.episode_frames(3)["task_index"].unique().to_list() == [1]
    assert ds.episodes["source"].to_list() == ["scripted"] * 3 + ["teleop"]
    assert ds.episodes["data/file_index"].to_list() == [0, 1, 2, 3]


def test_the_dataset_records_its_world(dataset) -> None:
    root, eps = dataset
    ds = LeRobotDataset(root)
    assert ds.benchmark == BENCHMARK
    scenes = ds.episodes["scene"].to_list()
    assert scenes == [e.meta["scene"] for e in eps] == ["fixed", "randomized", "fixed"]
    assert ds.scenes == list(SCENES)


def _snapshot(root: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in root.rglob("*") if p.is_file() and ".tract" not in p.parts}


def test_append_refuses_another_benchmark_and_writes_nothing(dataset) -> None:
    root, _ = dataset
    before = _snapshot(root)
    other = make_episode(8, 12)
    other.meta["benchmark"] = "wipe-v9"
    with pytest.raises(UsageError, match=f"benchmark wipe-v9, .* holds {BENCHMARK} episodes") as err:
        LeRobotWriter(root).append(other)
    assert "\n" not in str(err.value)
    assert _snapshot(root) == before
    _assert_no_stray_files(root)


def test_a_dataset_from_before_the_benchmark_reads_as_wipe_v1(dataset) -> None:
    root, _ = dataset
    info_path = root / "meta/info.json"
    info = json.loads(info_path.read_text())
    del info["tract"]  # what a dataset written before the benchmark was recorded holds
    info_path.write_text(json.dumps(info))
    assert LeRobotDataset(root).benchmark == LEGACY_BENCHMARK
    before = _snapshot(root)
    with pytest.raises(UsageError, match=f"holds {LEGACY_BENCHMARK} episodes"):
        LeRobotWriter(root).append(make_episode(8, 12))
    assert _snapshot(root) == before


def test_append_needs_the_world_in_the_meta(tmp_path: Path) -> None:
    ep = make_episode(0, 10)
    del ep.meta["scene"]
    with pytest.raises(ValueError, match="scene"):
        LeRobotWriter(tmp_path / "ds").append(ep)
    assert not (tmp_path / "ds" / "meta").exists()


def test_append_refuses_a_different_camera_shape(dataset) -> None:
    root, _ = dataset
    with pytest.raises(UsageError, match=r"observation\.images"):
        LeRobotWriter(root).append(make_episode(9, 10, size=32))
    assert len(LeRobotDataset(root)) == 3
    _assert_no_stray_files(root)


def test_delete_renumbers_and_keeps_files_consistent(dataset) -> None:
    root, eps = dataset
    LeRobotWriter(root).delete(1)
    ds = LeRobotDataset(root)
    assert len(ds) == 2 and ds.num_frames == LENGTHS[0] + LENGTHS[2]
    assert ds.episodes["episode_index"].to_list() == [0, 1]
    assert ds.episodes["dataset_from_index"].to_list() == [0, LENGTHS[0]]
    assert ds.frames["index"].to_list() == list(range(ds.num_frames))
    _assert_same(ds.episode(0), eps[0])
    _assert_same(ds.episode(1), eps[2])
    stats = json.loads((root / "meta/stats.json").read_text())
    state = np.concatenate([eps[0].state, eps[2].state]).astype(np.float64)
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), rtol=1e-6, atol=1e-9)
    assert stats["episode_index"]["max"] == [1]
    _assert_no_stray_files(root)
    with pytest.raises(UsageError, match="no episode 5"):
        LeRobotWriter(root).delete(5)


def test_delete_every_episode_leaves_an_empty_dataset(dataset) -> None:
    root, _ = dataset
    for _ in LENGTHS:
        LeRobotWriter(root).delete(0)
    ds = LeRobotDataset(root)
    assert len(ds) == 0 and ds.num_frames == 0
    _assert_no_stray_files(root)
    LeRobotWriter(root).append(make_episode(3, 12))
    assert len(LeRobotDataset(root)) == 1


def test_consolidate_merges_into_file_000(dataset) -> None:
    root, eps = dataset
    LeRobotWriter(root).consolidate()
    ds = LeRobotDataset(root)
    assert set(ds.episodes["data/file_index"]) == {0}
    assert set(ds.episodes["videos/observation.images.wrist/file_index"]) == {0}
    starts = ds.episodes["videos/observation.images.wrist/from_timestamp"].to_list()
    assert starts == pytest.approx([0.0, LENGTHS[0] / 30, (LENGTHS[0] + LENGTHS[1]) / 30])
    for i, ep in enumerate(eps):
        _assert_same(ds.episode(i), ep)
    _assert_no_stray_files(root)


def test_consolidate_respects_the_size_limits(tmp_path: Path) -> None:
    cfg = DatasetConfig(data_files_size_in_mb=0.01, video_files_size_in_mb=0.03)
    eps = [make_episode(s, 30) for s in range(4)]
    writer = LeRobotWriter(tmp_path / "ds", cfg)
    for ep in eps:
        writer.append(ep)
    writer.consolidate()
    ds = LeRobotDataset(tmp_path / "ds")
    assert 1 < ds.episodes["data/file_index"].n_unique() < 4
    for f in ds.data_files():
        assert f.stat().st_size <= 0.01 * 1024 * 1024
    for i, ep in enumerate(eps):
        _assert_same(ds.episode(i), ep)
    _assert_no_stray_files(tmp_path / "ds")


def test_refuses_a_directory_that_is_not_a_dataset(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(UsageError, match="not a LeRobot"):
        LeRobotWriter(tmp_path)
    with pytest.raises(UsageError, match="is a file"):
        LeRobotWriter(tmp_path / "notes.txt")
    with pytest.raises(UsageError, match="not a LeRobot"):
        LeRobotDataset(tmp_path)
