"""LeRobot v3.0 dataset layout, writer (:class:`LeRobotWriter`) and reader (:class:`LeRobotDataset`).

Layout (paths relative to the dataset root)::

    meta/info.json                                   codebase_version "v3.0", fps, typed features,
                                                     "tract": {"benchmark": ...} (ours)
    meta/stats.json                                  mean/std/min/max/count per numeric feature
    meta/tasks.parquet                               task -> task_index
    meta/episodes/chunk-000/file-000.parquet         one row per episode (boundaries, stats, ours)
    data/chunk-CCC/file-FFF.parquet                  one row per frame, many episodes per file
    videos/observation.images.<cam>/chunk-CCC/file-FFF.mp4
    .tract/                                          lock, staging area and journal (ours)

Videos are VP9 MP4s, one encode per episode, remuxed later and never re-encoded
(:mod:`tract_core.data.video`). Every mutation, all of ``meta/`` included, is one crash-safe
transaction (:mod:`tract_core.data.transaction`, which describes the commit protocol), and every
open (reader or writer) first rolls forward an interrupted one, so the dataset always loads with
every finished episode. Appending writes new files under fresh file indices;
:meth:`LeRobotWriter.consolidate` and :meth:`LeRobotWriter.delete` rewrite the dataset into
``file-000`` onwards within the size limits, renumbering episodes and frames.

A dataset holds episodes of one benchmark (:data:`tract_core.world.BENCHMARK` when written): each
episode's ``Episode.meta["benchmark"]`` must match the dataset's, so the demonstrations of two
worlds never mix. A dataset written before the benchmark was recorded reads as ``wipe-v1``.
"""

from __future__ import annotations

import contextlib
import json
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cached_property, partial
from itertools import groupby, pairwise
from pathlib import Path

import numpy as np
import polars as pl

from tract_core.data.episode import Episode
from tract_core.data.transaction import TRACT_DIR, Transaction, locked, transaction
from tract_core.data.video import VideoCodec, VideoPacker, decode_video, encode_video, frame_of
from tract_core.errors import UsageError
from tract_core.spaces import ACTION_DIM, ACTION_NAMES, STATE_DIM, STATE_NAMES
from tract_core.task_graph import WIPING_GRAPH
from tract_core.world import LEGACY_BENCHMARK

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
IMAGE_PREFIX = "observation.images."
STAT_NAMES = ("mean", "std", "min", "max")
REQUIRED_META = ("source", "benchmark", "scene")  # Episode.meta keys every written episode has
_MB = 1024 * 1024
# pandas metadata that makes "task" the index of meta/tasks.parquet, as LeRobot's pandas loader expects
_TASKS_PANDAS_META = {
    "index_columns": ["task"],
    "column_indexes": [],
    "columns": [
        {"name": n, "field_name": n, "pandas_type": pt, "numpy_type": nt, "metadata": None}
        for n, pt, nt in (("task_index", "int64", "int64"), ("task", "unicode", "object"))
    ],
}


@dataclass(frozen=True)
class DatasetConfig:
    fps: int = 30
    robot_type: str = "franka_panda"
    chunks_size: int = 1000  # files per chunk directory
    data_files_size_in_mb: float = 100.0
    video_files_size_in_mb: float = 200.0
    codec: VideoCodec = field(default_factory=VideoCodec)


# ---------------------------------------------------------------------------------------------
# features and per-frame table


def _scalar(dtype: str) -> dict:
    return {"dtype": dtype, "shape": [1], "names": None}


def build_features(image_shapes: dict[str, tuple[int, int, int]], cfg: DatasetConfig) -> dict:
    """info.json ``features`` for cameras ``{name: (H, W, 3)}``."""
    features: dict = {
        "observation.state": {"dtype": "float32", "shape": [STATE_DIM], "names": list(STATE_NAMES)},
        "action": {"dtype": "float32", "shape": [ACTION_DIM], "names": list(ACTION_NAMES)},
        "phase": _scalar("int64"),
        "friction.condition": _scalar("string"),
        "friction.board_mu": _scalar("float32"),
        "source": _scalar("string"),
    }
    for cam, (h, w, c) in sorted(image_shapes.items()):
        features[IMAGE_PREFIX + cam] = {
            "dtype": "video",
            "shape": [h, w, c],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": h,
                "video.width": w,
                "video.codec": cfg.codec.canonical_name,
                "video.pix_fmt": cfg.codec.pix_fmt,
                "video.is_depth_map": False,
                "video.fps": cfg.fps,
                "video.channels": c,
                "has_audio": False,
            },
        }
    features["timestamp"] = _scalar("float32")
    for key in ("frame_index", "episode_index", "index", "task_index"):
        features[key] = _scalar("int64")
    return features


def _frame_table(ep: Episode, episode_index: int, index_from: int, task_index: int, fps: int) -> pl.DataFrame:
    T = len(ep)
    friction = ep.meta.get("friction") or {}
    mu = friction.get("board_mu")
    frame = np.arange(T, dtype=np.int64)
    return pl.DataFrame(
        [
            pl.Series("observation.state", ep.state.astype(np.float32)),
            pl.Series("action", ep.action.astype(np.float32)),
            pl.Series("phase", ep.phase.astype(np.int64)),
            pl.Series("friction.condition", [friction.get("condition")] * T, dtype=pl.String),
            pl.Series("friction.board_mu", [mu] * T, dtype=pl.Float32),
            pl.Series("source", [ep.meta["source"]] * T, dtype=pl.String),
            pl.Series("timestamp", (frame / fps).astype(np.float32)),
            pl.Series("frame_index", frame),
            pl.Series("episode_index", np.full(T, episode_index, dtype=np.int64)),
            pl.Series("index", index_from + frame),
            pl.Series("task_index", np.full(T, task_index, dtype=np.int64)),
        ]
    )


# ---------------------------------------------------------------------------------------------
# statistics: per episode in the episodes table, pooled into meta/stats.json


def _numeric_keys(features: dict) -> list[str]:
    return [k for k, f in features.items() if f["dtype"] in ("float32", "float64", "int64")]


def _column_stats(frames: pl.DataFrame, features: dict) -> dict[str, dict[str, np.ndarray]]:
    out = {}
    for key in _numeric_keys(features):
        x = frames[key].to_numpy().astype(np.float64).reshape(len(frames), -1)
        out[key] = _moments(x)
    return out


def _image_stats(video: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel moments of pixel values in [0, 1], shaped (3, 1, 1) as LeRobot keeps them.

    Exact, from each channel's 256-bin histogram (a float pass over T*H*W pixels costs ~10x more).
    """
    v = np.arange(256) / 255.0
    hist = np.stack([np.bincount(video[..., c].ravel(), minlength=256) for c in range(video.shape[-1])])
    p = hist / hist.sum(axis=1, keepdims=True)
    mean = p @ v
    std = np.sqrt(np.einsum("cv,cv->c", p, (v[None] - mean[:, None]) ** 2))
    seen = hist > 0
    lo = v[seen.argmax(axis=1)]
    hi = v[255 - seen[:, ::-1].argmax(axis=1)]
    col = (-1, 1, 1)
    return {
        "mean": mean.reshape(col),
        "std": std.reshape(col),
        "min": lo.reshape(col),
        "max": hi.reshape(col),
        "count": np.array([len(video)]),
    }


def _moments(x: np.ndarray) -> dict[str, np.ndarray]:
    """Per-column moments of x[N, D], ignoring NaN."""
    with warnings.catch_warnings():  # an all-missing column (e.g. no board friction) gives NaN, not noise
        warnings.simplefilter("ignore", RuntimeWarning)
        return {
            "mean": np.nanmean(x, axis=0),
            "std": np.nanstd(x, axis=0),
            "min": np.nanmin(x, axis=0),
            "max": np.nanmax(x, axis=0),
            "count": np.array([x.shape[0]]),
        }


def aggregate_stats(per_episode: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Pool episode moments: N = Σn_i, μ = Σn_i μ_i / N, σ² = Σn_i (σ_i² + (μ_i - μ)²) / N."""
    n = np.array([float(s["count"][0]) for s in per_episode])
    w = (n / n.sum()).reshape(-1, *([1] * np.ndim(per_episode[0]["mean"])))
    means = np.stack([s["mean"] for s in per_episode])
    stds = np.stack([s["std"] for s in per_episode])
    mean = (w * means).sum(axis=0)
    var = (w * (stds**2 + (means - mean) ** 2)).sum(axis=0)
    return {
        "mean": mean,
        "std": np.sqrt(var),
        "min": np.stack([s["min"] for s in per_episode]).min(axis=0),
        "max": np.stack([s["max"] for s in per_episode]).max(axis=0),
        "count": np.array([int(n.sum())]),
    }


def _stats_columns(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, list]:
    """Episode-row columns ``stats/<feature>/<stat>`` for per-episode moments."""
    return {f"stats/{key}/{stat}": v.tolist() for key, s in stats.items() for stat, v in s.items()}


def _stat_dtype(shape: list[int], stat: str) -> pl.DataType:
    if stat == "count":
        return pl.List(pl.Int64)
    dtype: pl.DataType = pl.Float64
    for _ in range(3 if len(shape) == 3 else 1):
        dtype = pl.List(dtype)
    return dtype


def _stats_keys(features: dict) -> list[str]:
    return [k for k, f in features.items() if f["dtype"] == "video" or k in _numeric_keys(features)]


def _episode_schema(features: dict) -> dict[str, pl.DataType]:
    schema: dict[str, pl.DataType] = {
        "episode_index": pl.Int64,
        "tasks": pl.List(pl.String),
        "length": pl.Int64,
        "data/chunk_index": pl.Int64,
        "data/file_index": pl.Int64,
        "dataset_from_index": pl.Int64,
        "dataset_to_index": pl.Int64,
    }
    for key in _video_keys(features):
        schema[f"videos/{key}/chunk_index"] = pl.Int64
        schema[f"videos/{key}/file_index"] = pl.Int64
        schema[f"videos/{key}/from_timestamp"] = pl.Float64
        schema[f"videos/{key}/to_timestamp"] = pl.Float64
    schema["meta/episodes/chunk_index"] = pl.Int64
    schema["meta/episodes/file_index"] = pl.Int64
    for key in _stats_keys(features):
        for stat in (*STAT_NAMES, "count"):
            schema[f"stats/{key}/{stat}"] = _stat_dtype(features[key]["shape"], stat)
    schema |= {
        "seed": pl.Int64,
        "benchmark": pl.String,  # the world it was recorded in (tract_core.world.BENCHMARK)
        "scene": pl.String,  # fixed or randomized holder pose
        "friction": pl.String,  # JSON: condition, board friction, patches
        "friction.condition": pl.String,
        "friction.board_mu": pl.Float64,
        "source": pl.String,
        "success": pl.Boolean,
        "wipe_completion": pl.Float64,
        "rework_count": pl.Int64,
        "phase_sequence": pl.List(pl.Int64),  # run-length-collapsed phase labels, e.g. [0,1,2,3,4,2,3,4,5]
        "meta": pl.String,  # the full Episode.meta as JSON
    }
    return schema


def _episode_stats(row: dict, features: dict) -> dict[str, dict[str, np.ndarray]]:
    return {
        k: {s: np.asarray(row[f"stats/{k}/{s}"], dtype=np.float64) for s in (*STAT_NAMES, "count")}
        for k in _stats_keys(features)
    }


def _stats_json(episodes: pl.DataFrame, features: dict) -> dict:
    rows = episodes.to_dicts()
    if not rows:
        return {}
    per_ep = [_episode_stats(r, features) for r in rows]
    out = {}
    for key in _stats_keys(features):
        agg = aggregate_stats([s[key] for s in per_ep])
        out[key] = {s: v.tolist() for s, v in agg.items()}
    return out


# ---------------------------------------------------------------------------------------------
# metadata


def _next_loc(last: dict | None, stream: str, chunks_size: int) -> tuple[int, int]:
    """(chunk_index, file_index) of the file after episode row ``last``'s in ``stream`` ("data/", ...)."""
    k = last[stream + "chunk_index"] * chunks_size + last[stream + "file_index"] + 1 if last else 0
    return divmod(k, chunks_size)


def _staged_file(tx: Transaction, template: str, k: int, chunks_size: int, **fields: str) -> Path:
    """Staged path of the k-th file of a stream written from scratch, ``chunks_size`` files per chunk."""
    chunk, file = divmod(k, chunks_size)
    return tx.stage(template.format(chunk_index=chunk, file_index=file, **fields))


def _video_keys(features: dict) -> list[str]:
    return [k for k, f in features.items() if f["dtype"] == "video"]


def is_dataset(root: str | Path) -> bool:
    """Whether ``root`` holds a LeRobot v3.0 dataset (``meta/info.json`` with that version)."""
    info = Path(root) / INFO_PATH
    if not info.is_file():
        return False
    try:
        return json.loads(info.read_text()).get("codebase_version") == CODEBASE_VERSION
    except (OSError, ValueError):
        return False


@dataclass
class _Meta:
    info: dict
    episodes: pl.DataFrame
    tasks: pl.DataFrame  # task_index, task

    @classmethod
    def load(cls, root: Path) -> _Meta:
        info = json.loads((root / INFO_PATH).read_text())
        return cls(info, pl.read_parquet(root / EPISODES_PATH), pl.read_parquet(root / TASKS_PATH))

    @property
    def features(self) -> dict:
        return self.info["features"]

    def data_file(self, row: dict) -> str:
        return self.info["data_path"].format(
            chunk_index=row["data/chunk_index"], file_index=row["data/file_index"]
        )

    def video_file(self, row: dict, key: str) -> str:
        return self.info["video_path"].format(
            video_key=key,
            chunk_index=row[f"videos/{key}/chunk_index"],
            file_index=row[f"videos/{key}/file_index"],
        )

    def files(self) -> set[str]:
        out = set()
        for row in self.episodes.to_dicts():
            out.add(self.data_file(row))
            out.update(self.video_file(row, k) for k in _video_keys(self.features))
        return out

    def stage(self, tx: Transaction) -> None:
        """Stage info, stats, tasks and episodes for the current tables."""
        n_frames = int(self.episodes["length"].sum()) if len(self.episodes) else 0
        n_eps = len(self.episodes)
        self.info |= {
            "total_episodes": n_eps,
            "total_frames": n_frames,
            "total_tasks": len(self.tasks),
            "splits": {"train": f"0:{n_eps}"},
        }
        tx.write_json(INFO_PATH, self.info)
        tx.write_json(STATS_PATH, _stats_json(self.episodes, self.features))
        schema = self.tasks.to_arrow().schema.with_metadata({"pandas": json.dumps(_TASKS_PANDAS_META)})
        self.tasks.write_parquet(tx.stage(TASKS_PATH), arrow_schema=schema)
        self.episodes.write_parquet(tx.stage(EPISODES_PATH))


def dataset_benchmark(info: dict) -> str:
    """The benchmark of a dataset's episodes, from its ``meta/info.json``."""
    return info.get("tract", {}).get("benchmark", LEGACY_BENCHMARK)


def _new_info(features: dict, cfg: DatasetConfig, benchmark: str) -> dict:
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": cfg.robot_type,
        "total_episodes": 0,
        "total_frames": 0,
        "total_tasks": 0,
        "chunks_size": cfg.chunks_size,
        "data_files_size_in_mb": cfg.data_files_size_in_mb,
        "video_files_size_in_mb": cfg.video_files_size_in_mb,
        "fps": cfg.fps,
        "splits": {},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if _video_keys(features) else None,
        "features": features,
        "tract": {"benchmark": benchmark},
    }


def _json_default(x: object) -> object:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def phase_runs(phase: np.ndarray) -> list[int]:
    """Run-length-collapsed phase labels: [0,0,1,1,1,2] -> [0,1,2]."""
    return [int(k) for k, _ in groupby(phase.tolist())]


def rework_count(phase: np.ndarray) -> int:
    """Number of registered rework transitions (P4 -> P2) in a framewise phase sequence."""
    return sum(WIPING_GRAPH.is_rework(a, b) for a, b in pairwise(phase_runs(phase)))


def _episode_row(ep: Episode, features: dict, frames: pl.DataFrame) -> dict:
    meta = ep.meta
    friction = meta.get("friction") or {}
    row: dict = {
        "tasks": [ep.task],
        "length": len(ep),
        "meta/episodes/chunk_index": 0,
        "meta/episodes/file_index": 0,
        "seed": meta.get("seed"),
        "benchmark": meta["benchmark"],
        "scene": meta["scene"],
        "friction": json.dumps(friction, default=_json_default),
        "friction.condition": friction.get("condition"),
        "friction.board_mu": friction.get("board_mu"),
        "source": meta["source"],
        "success": meta.get("success"),
        "wipe_completion": meta.get("wipe_completion"),
        "rework_count": rework_count(ep.phase),
        "phase_sequence": phase_runs(ep.phase),
        "meta": json.dumps(meta, default=_json_default),
    }
    stats = _column_stats(frames, features)
    for cam, video in ep.images.items():
        stats[IMAGE_PREFIX + cam] = _image_stats(video)
    return row | _stats_columns(stats)


# ---------------------------------------------------------------------------------------------
# writer


class LeRobotWriter:
    """Appends, deletes and consolidates episodes of a LeRobot v3.0 dataset at ``root``.

    Every call is one transaction (see the module docstring), so several writers (``tract demos``,
    the dashboard) may share a dataset. ``root`` must be missing, empty, or a v3.0 dataset.
    """

    def __init__(self, root: str | Path, cfg: DatasetConfig = DatasetConfig()) -> None:
        self.root = Path(root)
        self.cfg = cfg
        if self.root.exists() and not self.root.is_dir():
            raise UsageError(f"{self.root} is a file, not a dataset directory")
        if self.root.is_dir() and not is_dataset(self.root):
            stray = [p.name for p in self.root.iterdir() if p.name != TRACT_DIR]
            if stray:
                raise UsageError(
                    f"{self.root} is not empty and is not a LeRobot v3.0 dataset; refusing to write"
                )

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[tuple[Transaction, _Meta | None]]:
        """A transaction on the dataset with its committed metadata (None while there is no dataset)."""
        with transaction(self.root) as tx:
            yield tx, (_Meta.load(self.root) if is_dataset(self.root) else None)

    def append(self, ep: Episode) -> int:
        """Add one episode (committed atomically); returns its episode_index."""
        missing = [k for k in REQUIRED_META if k not in ep.meta]
        if missing:
            raise ValueError(f"Episode.meta needs {missing} (source: 'scripted' or 'teleop')")
        if len(ep) == 0:
            raise ValueError("cannot write an episode with no frames")
        features = build_features({c: v.shape[1:] for c, v in ep.images.items()}, self.cfg)
        with self._transaction() as (tx, meta):
            benchmark = ep.meta["benchmark"]
            if meta is None:
                meta = _Meta(
                    _new_info(features, self.cfg, benchmark),
                    pl.DataFrame(schema=_episode_schema(features)),
                    pl.DataFrame(schema={"task_index": pl.Int64, "task": pl.String}),
                )
            elif dataset_benchmark(meta.info) != benchmark:
                raise UsageError(
                    f"episode was recorded on benchmark {benchmark}, the dataset at {self.root} holds "
                    f"{dataset_benchmark(meta.info)} episodes; write it to a new dataset"
                )
            elif meta.features != features:
                differ = sorted(
                    k
                    for k in features.keys() | meta.features.keys()
                    if features.get(k) != meta.features.get(k)
                )
                raise UsageError(f"episode does not fit the dataset at {self.root}: features {differ} differ")
            self._append(tx, meta, ep)
            return len(meta.episodes) - 1

    def _append(self, tx: Transaction, meta: _Meta, ep: Episode) -> None:
        fps = meta.info["fps"]
        if ep.task not in meta.tasks["task"].to_list():
            meta.tasks = pl.concat(
                [meta.tasks, pl.DataFrame({"task_index": [len(meta.tasks)], "task": [ep.task]})]
            )
        task_index = meta.tasks.filter(pl.col("task") == ep.task)["task_index"][0]
        episode_index = len(meta.episodes)
        index_from = int(meta.episodes["length"].sum()) if episode_index else 0
        last = meta.episodes.row(-1, named=True) if episode_index else None
        frames = _frame_table(ep, episode_index, index_from, task_index, fps)
        row = _episode_row(ep, meta.features, frames) | {
            "episode_index": episode_index,
            "dataset_from_index": index_from,
            "dataset_to_index": index_from + len(ep),
        }
        chunks = meta.info["chunks_size"]
        row["data/chunk_index"], row["data/file_index"] = _next_loc(last, "data/", chunks)
        frames.write_parquet(tx.stage(meta.data_file(row)))
        for key in _video_keys(meta.features):
            k = f"videos/{key}/"
            row[k + "chunk_index"], row[k + "file_index"] = _next_loc(last, k, chunks)
            row[k + "from_timestamp"], row[k + "to_timestamp"] = 0.0, len(ep) / fps
            video = ep.images[key.removeprefix(IMAGE_PREFIX)]
            encode_video(tx.stage(meta.video_file(row, key)), video, fps, self.cfg.codec)
        meta.episodes = pl.concat([meta.episodes, pl.DataFrame([row], schema=meta.episodes.schema)])
        meta.stage(tx)
        tx.commit()

    def delete(self, episode_index: int) -> None:
        """Remove one episode and rewrite the dataset with episodes and frames renumbered."""
        with self._transaction() as (tx, meta):
            if meta is None or not 0 <= episode_index < len(meta.episodes):
                raise UsageError(f"{self.root} has no episode {episode_index}")
            self._rewrite(tx, meta, [i for i in range(len(meta.episodes)) if i != episode_index])

    def consolidate(self) -> None:
        """Merge all episodes into as few files (from file-000) as the size limits allow."""
        with self._transaction() as (tx, meta):
            if meta is None:
                return
            streams = ["data/", *(f"videos/{k}/" for k in _video_keys(meta.features))]
            locs = meta.episodes.select(pl.col(f"{p}{c}_index") for p in streams for c in ("chunk", "file"))
            if locs.is_empty() or locs.max_horizontal().max() == 0:
                return  # already one file per stream
            self._rewrite(tx, meta, list(range(len(meta.episodes))))

    def _rewrite(self, tx: Transaction, meta: _Meta, keep: list[int]) -> None:
        info, fps, chunks = meta.info, meta.info["fps"], meta.info["chunks_size"]
        old = meta.episodes.to_dicts()
        rows = [dict(old[i]) for i in keep]
        # frames: renumber episode_index and index, pack into data files
        sources: dict[str, pl.DataFrame] = {}
        tables, index_from = [], 0
        for new_i, row in enumerate(rows):
            path = meta.data_file(row)
            if path not in sources:
                sources[path] = pl.read_parquet(self.root / path)
            t = sources[path].filter(pl.col("episode_index") == row["episode_index"]).sort("frame_index")
            t = t.with_columns(
                episode_index=pl.lit(new_i, pl.Int64),
                index=pl.int_range(index_from, index_from + len(t), dtype=pl.Int64),
            )
            row |= _stats_columns(_column_stats(t, meta.features)) | {
                "episode_index": new_i,
                "dataset_from_index": index_from,
                "dataset_to_index": index_from + len(t),
            }
            tables.append(t)
            index_from += len(t)
        files: list[list[pl.DataFrame]] = []
        limit, size = info["data_files_size_in_mb"] * _MB, 0.0
        for row, t in zip(rows, tables, strict=True):
            if not files or size + t.estimated_size() > limit:
                files.append([])
                size = 0.0
            files[-1].append(t)
            size += t.estimated_size()
            row["data/chunk_index"], row["data/file_index"] = divmod(len(files) - 1, chunks)
        for k, batch in enumerate(files):
            pl.concat(batch).write_parquet(_staged_file(tx, DATA_PATH, k, chunks))
        # videos: lossless remux of each episode's packets
        for key in _video_keys(meta.features):
            new_file = partial(_staged_file, tx, VIDEO_PATH, chunks_size=chunks, video_key=key)
            with VideoPacker(info["video_files_size_in_mb"] * _MB, fps, new_file) as packer:
                for row in rows:
                    first = frame_of(row[f"videos/{key}/from_timestamp"], fps)
                    k, start = packer.add(self.root / meta.video_file(row, key), first, row["length"])
                    row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"] = divmod(k, chunks)
                    row[f"videos/{key}/from_timestamp"] = start / fps
                    row[f"videos/{key}/to_timestamp"] = (start + row["length"]) / fps
        tx.deletes.extend(meta.files())
        meta.episodes = pl.DataFrame(rows, schema=meta.episodes.schema)
        meta.stage(tx)
        tx.commit()


# ---------------------------------------------------------------------------------------------
# reader


class LeRobotDataset:
    """Read a LeRobot v3.0 dataset: metadata, frames (polars), decoded videos, :class:`Episode`s."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        if not is_dataset(self.root):
            raise UsageError(f"{self.root} is not a LeRobot v3.0 dataset (no meta/info.json of that version)")
        # a dataset written by tract may hold an interrupted transaction: roll it forward first
        with locked(self.root) if (self.root / TRACT_DIR).is_dir() else contextlib.nullcontext():
            meta = _Meta.load(self.root)
        self._meta = meta
        self.info: dict = meta.info
        self.episodes: pl.DataFrame = meta.episodes
        self.tasks: pl.DataFrame = meta.tasks
        self.stats: dict = json.loads((self.root / STATS_PATH).read_text())

    @property
    def fps(self) -> int:
        return self.info["fps"]

    @property
    def features(self) -> dict:
        return self.info["features"]

    @property
    def cameras(self) -> list[str]:
        return [k.removeprefix(IMAGE_PREFIX) for k in _video_keys(self.features)]

    @property
    def benchmark(self) -> str:
        return dataset_benchmark(self.info)

    @property
    def scenes(self) -> list[str]:
        """The scenes its episodes were recorded in (none recorded before the benchmark was)."""
        if "scene" not in self.episodes.columns:
            return []
        return sorted(set(self.episodes["scene"].drop_nulls()))

    @property
    def num_frames(self) -> int:
        return self.info["total_frames"]

    def __len__(self) -> int:
        return len(self.episodes)

    def __iter__(self) -> Iterator[Episode]:
        return (self.episode(i) for i in range(len(self)))

    def _row(self, episode_index: int) -> dict:
        if not 0 <= episode_index < len(self):
            raise IndexError(f"episode {episode_index} not in 0..{len(self) - 1}")
        return self.episodes.row(episode_index, named=True)

    def data_files(self) -> list[Path]:
        return [self.root / p for p in sorted({self._meta.data_file(r) for r in self.episodes.to_dicts()})]

    @cached_property
    def frames(self) -> pl.DataFrame:
        """Every frame of every episode, ordered by global ``index``."""
        if not len(self):
            return pl.DataFrame()
        return pl.concat([pl.read_parquet(p) for p in self.data_files()]).sort("index")

    def episode_frames(self, episode_index: int) -> pl.DataFrame:
        row = self._row(episode_index)
        return (
            pl.scan_parquet(self.root / self._meta.data_file(row))
            .filter(pl.col("episode_index") == episode_index)
            .sort("frame_index")
            .collect()
        )

    def video(self, episode_index: int, camera: str) -> np.ndarray:
        """Decoded frames of one camera for one episode, uint8[T, H, W, 3] RGB."""
        row = self._row(episode_index)
        key = IMAGE_PREFIX + camera
        first = frame_of(row[f"videos/{key}/from_timestamp"], self.fps)
        return decode_video(self.root / self._meta.video_file(row, key), first, row["length"], self.fps)

    def episode(self, episode_index: int) -> Episode:
        row = self._row(episode_index)
        t = self.episode_frames(episode_index)
        return Episode(
            images={cam: self.video(episode_index, cam) for cam in self.cameras},
            state=t["observation.state"].to_numpy().astype(np.float32),
            action=t["action"].to_numpy().astype(np.float32),
            phase=t["phase"].to_numpy().astype(np.int64),
            task=row["tasks"][0],
            meta=json.loads(row["meta"]),
        )
