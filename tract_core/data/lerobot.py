"""LeRobot v3.0 dataset writer (:class:`LeRobotWriter`) and reader (:class:`LeRobotDataset`).

Layout (paths relative to the dataset root)::

    meta/info.json                                   codebase_version "v3.0", fps, typed features
    meta/stats.json                                  mean/std/min/max/count per numeric feature
    meta/tasks.parquet                               task -> task_index
    meta/episodes/chunk-000/file-000.parquet         one row per episode (boundaries, stats, ours)
    data/chunk-CCC/file-FFF.parquet                  one row per frame, many episodes per file
    videos/observation.images.<cam>/chunk-CCC/file-FFF.mp4
    .tract/                                          lock, staging area and journal (ours)

Videos are VP9 (libvpx, yuv444p, CRF 20) in MP4 through PyAV. Every episode is encoded on its own,
so it starts on a key frame, and merging or dropping episodes later is a lossless packet remux
(LeRobot concatenates its video files the same way); no frame is ever encoded twice.

Commit protocol (a redo journal; every mutation is one transaction under ``.tract/lock``):

1. Recover: if ``.tract/journal.json`` exists, finish it (step 4); then delete ``.tract/staging``,
   which holds only files of transactions that never committed.
2. Stage: write every new or replaced file (data, videos, all of ``meta/``) under
   ``.tract/staging/<id>/`` and fsync it. Nothing visible has changed yet.
3. Commit: write the journal (the list of staged -> final moves and of obsolete files) to a temp
   file, fsync it and ``os.replace`` it to ``.tract/journal.json``. This rename is the commit point.
4. Apply: ``os.replace`` each staged file onto its final path, delete the obsolete files, delete
   the journal. Every step is idempotent, so step 1 can redo it after a crash.

A process killed at any moment therefore leaves either the previous dataset (plus staging garbage
that the next open removes) or a committed journal that the next open (reader or writer) rolls
forward: the dataset always loads with every finished episode. Appending writes new files under
fresh file indices; :meth:`LeRobotWriter.consolidate` and :meth:`LeRobotWriter.delete` rewrite
the dataset into ``file-000`` onwards within the size limits, renumbering episodes and frames.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import uuid
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cached_property
from itertools import groupby, pairwise
from pathlib import Path

import av
import numpy as np
import polars as pl

from tract_core.data.episode import Episode
from tract_core.errors import UsageError
from tract_core.spaces import ACTION_DIM, ACTION_NAMES, STATE_DIM, STATE_NAMES
from tract_core.task_graph import WIPING_GRAPH

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
IMAGE_PREFIX = "observation.images."
STAT_NAMES = ("mean", "std", "min", "max")
_TRACT = ".tract"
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
class VideoCodec:
    """Encoder settings; a dataset keeps one codec so that its files can be remuxed together."""

    name: str = "libvpx-vp9"
    pix_fmt: str = "yuv444p"  # no chroma subsampling: at 64x64, 4:2:0 would leave 32x32 colour
    options: tuple[tuple[str, str], ...] = (
        ("crf", "20"),
        ("b", "0"),  # constant quality
        ("deadline", "realtime"),
        ("cpu-used", "8"),
        ("lag-in-frames", "0"),  # no hidden alt-ref frames: one packet per frame, pts == dts
        ("g", "30"),  # a key frame every second keeps random access cheap
    )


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
                "video.codec": av.codec.Codec(cfg.codec.name, "w").canonical_name,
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
        out[key] = _moments(x, axis=0)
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


def _moments(x: np.ndarray, axis: int) -> dict[str, np.ndarray]:
    with warnings.catch_warnings():  # an all-missing column (e.g. no board friction) gives NaN, not noise
        warnings.simplefilter("ignore", RuntimeWarning)
        return {
            "mean": np.nanmean(x, axis=axis),
            "std": np.nanstd(x, axis=axis),
            "min": np.nanmin(x, axis=axis),
            "max": np.nanmax(x, axis=axis),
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
# video: encode one episode, remux episodes between files, decode one episode


def _encode_video(path: Path, frames: np.ndarray, fps: int, codec: VideoCodec) -> None:
    with av.open(str(path), "w", format="mp4") as out:
        stream = out.add_stream(codec.name, rate=fps)
        stream.height, stream.width = frames.shape[1:3]
        stream.pix_fmt = codec.pix_fmt
        stream.options = dict(codec.options)
        for f in frames:
            out.mux(stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")))
        out.mux(stream.encode())


def _frame_of(t: Fraction | float, fps: int) -> int:
    return round(t * fps)


def _segment_packets(src: av.container.InputContainer, first: int, n: int, fps: int) -> list[av.Packet]:
    """The n packets of frames [first, first + n); the first must be a key frame."""
    stream = src.streams.video[0]
    src.seek(round(Fraction(first, fps) / stream.time_base), stream=stream)
    packets = []
    for p in src.demux(stream):
        if p.pts is None:
            continue
        k = _frame_of(p.pts * p.time_base, fps)
        if k >= first + n:
            break
        if k >= first:
            packets.append(p)
    frames = [_frame_of(p.pts * p.time_base, fps) for p in packets]
    if frames != list(range(first, first + n)) or not packets[0].is_keyframe:
        raise RuntimeError(f"{src.name}: frames {first}..{first + n} are not a key-frame-aligned run")
    return packets


@dataclass
class _VideoPacker:
    """Remuxes episode segments, in order, into files of at most ``limit`` bytes."""

    key: str
    limit: float
    chunks_size: int
    fps: int
    stage: Callable[[str], Path]
    _out: av.container.OutputContainer | None = None
    _stream: av.VideoStream | None = None
    _loc: tuple[int, int] = (0, -1)
    _frames: int = 0
    _bytes: int = 0

    def add(self, src: av.container.InputContainer, first: int, n: int) -> tuple[int, int, int]:
        """Append frames [first, first + n) of ``src``; returns (chunk, file, first frame in file)."""
        packets = _segment_packets(src, first, n, self.fps)
        size = sum(p.size for p in packets)
        if self._out is not None and self._bytes + size > self.limit:
            self.close()
        if self._out is None:
            self._loc = _next_loc(self._loc, self.chunks_size)
            path = self.stage(
                VIDEO_PATH.format(video_key=self.key, chunk_index=self._loc[0], file_index=self._loc[1])
            )
            self._out = av.open(str(path), "w", format="mp4")
            self._stream = self._out.add_stream_from_template(src.streams.video[0])
            self._frames = self._bytes = 0
        start = self._frames
        for k, p in enumerate(packets):
            p.pts = p.dts = round(Fraction(start + k, self.fps) / p.time_base)
            p.stream = self._stream
            self._out.mux(p)
        self._frames += n
        self._bytes += size
        return (*self._loc, start)

    def close(self) -> None:
        if self._out is not None:
            self._out.close()
        self._out = None


def decode_video(path: str | Path, first: int, n: int, fps: int) -> np.ndarray:
    """Frames [first, first + n) of an MP4 as uint8[n, H, W, 3] RGB."""
    with av.open(str(path)) as src:
        stream = src.streams.video[0]
        src.seek(round(Fraction(first, fps) / stream.time_base), stream=stream)
        out = []
        for frame in src.decode(stream):
            k = _frame_of(frame.pts * frame.time_base, fps)
            if k >= first:
                out.append(frame.to_ndarray(format="rgb24"))
            if len(out) == n:
                break
    if len(out) != n:
        raise RuntimeError(f"{path}: decoded {len(out)} of {n} frames from frame {first}")
    return np.stack(out)


# ---------------------------------------------------------------------------------------------
# transactions


def _next_loc(loc: tuple[int, int], chunks_size: int) -> tuple[int, int]:
    chunk, file = loc
    return (chunk + 1, 0) if file + 1 >= chunks_size else (chunk, file + 1)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _apply_journal(root: Path) -> None:
    journal = root / _TRACT / "journal.json"
    if not journal.exists():
        return
    todo = json.loads(journal.read_text())
    for staged, final in todo["moves"]:
        if (root / staged).exists():
            (root / final).parent.mkdir(parents=True, exist_ok=True)
            os.replace(root / staged, root / final)
    for rel in todo["deletes"]:
        path = root / rel
        path.unlink(missing_ok=True)
        with contextlib.suppress(OSError):  # keep non-empty directories
            path.parent.rmdir()
    journal.unlink()


def _recover(root: Path) -> None:
    _apply_journal(root)
    shutil.rmtree(root / _TRACT / "staging", ignore_errors=True)


@contextlib.contextmanager
def _locked(root: Path) -> Iterator[None]:
    """Exclusive lock on the dataset, with recovery of any interrupted transaction."""
    (root / _TRACT).mkdir(parents=True, exist_ok=True)
    with open(root / _TRACT / "lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            _recover(root)
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


class _Transaction:
    """Stages files under .tract/staging/<id>/ and commits them with one journal rename."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.dir = root / _TRACT / "staging" / uuid.uuid4().hex
        self.dir.mkdir(parents=True)
        self.moves: list[tuple[Path, str]] = []
        self.deletes: list[str] = []

    def stage(self, final: str) -> Path:
        """A fresh path to write the new content of ``final`` (relative to the root) to."""
        path = self.dir / f"{len(self.moves):06d}{Path(final).suffix}"
        self.moves.append((path, final))
        return path

    def write_json(self, final: str, obj: dict) -> None:
        self.stage(final).write_text(json.dumps(obj, indent=4))

    def commit(self) -> None:
        targets = {final for _, final in self.moves}
        for path, _ in self.moves:
            _fsync(path)
        journal = {
            "moves": [[str(p.relative_to(self.root)), final] for p, final in self.moves],
            "deletes": sorted(set(self.deletes) - targets),
        }
        tmp = self.root / _TRACT / "journal.json.tmp"
        tmp.write_text(json.dumps(journal))
        _fsync(tmp)
        os.replace(tmp, self.root / _TRACT / "journal.json")
        _apply_journal(self.root)
        shutil.rmtree(self.dir, ignore_errors=True)


# ---------------------------------------------------------------------------------------------
# metadata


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

    def stage(self, tx: _Transaction) -> None:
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


def _new_info(features: dict, cfg: DatasetConfig) -> dict:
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
    for key, s in stats.items():
        for stat, v in s.items():
            row[f"stats/{key}/{stat}"] = v.tolist()
    return row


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
            stray = [p.name for p in self.root.iterdir() if p.name != _TRACT]
            if stray:
                raise UsageError(
                    f"{self.root} is not empty and is not a LeRobot v3.0 dataset; refusing to write"
                )

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[tuple[_Transaction, _Meta | None]]:
        """Lock, recover, load the committed metadata; staged files of a failed call are dropped."""
        self.root.mkdir(parents=True, exist_ok=True)
        with _locked(self.root):
            tx = _Transaction(self.root)
            try:
                yield tx, (_Meta.load(self.root) if is_dataset(self.root) else None)
            finally:
                shutil.rmtree(tx.dir, ignore_errors=True)

    def append(self, ep: Episode) -> int:
        """Add one episode (committed atomically); returns its episode_index."""
        if "source" not in ep.meta:
            raise ValueError("Episode.meta needs 'source' ('scripted' or 'teleop')")
        if len(ep) == 0:
            raise ValueError("cannot write an episode with no frames")
        features = build_features({c: v.shape[1:] for c, v in ep.images.items()}, self.cfg)
        with self._transaction() as (tx, meta):
            if meta is None:
                meta = _Meta(
                    _new_info(features, self.cfg),
                    pl.DataFrame(schema=_episode_schema(features)),
                    pl.DataFrame(schema={"task_index": pl.Int64, "task": pl.String}),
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

    def _append(self, tx: _Transaction, meta: _Meta, ep: Episode) -> None:
        fps = meta.info["fps"]
        if ep.task not in meta.tasks["task"].to_list():
            meta.tasks = pl.concat(
                [meta.tasks, pl.DataFrame({"task_index": [len(meta.tasks)], "task": [ep.task]})]
            )
        task_index = meta.tasks.filter(pl.col("task") == ep.task)["task_index"][0]
        episode_index = len(meta.episodes)
        index_from = int(meta.episodes["length"].sum()) if episode_index else 0
        last = meta.episodes.tail(1).to_dicts()
        frames = _frame_table(ep, episode_index, index_from, task_index, fps)
        row = _episode_row(ep, meta.features, frames) | {
            "episode_index": episode_index,
            "dataset_from_index": index_from,
            "dataset_to_index": index_from + len(ep),
        }
        chunks = meta.info["chunks_size"]
        prev = (last[0]["data/chunk_index"], last[0]["data/file_index"]) if last else (0, -1)
        row["data/chunk_index"], row["data/file_index"] = _next_loc(prev, chunks)
        frames.write_parquet(tx.stage(meta.data_file(row)))
        for key in _video_keys(meta.features):
            k = f"videos/{key}/"
            prev = (last[0][k + "chunk_index"], last[0][k + "file_index"]) if last else (0, -1)
            row[k + "chunk_index"], row[k + "file_index"] = _next_loc(prev, chunks)
            row[k + "from_timestamp"], row[k + "to_timestamp"] = 0.0, len(ep) / fps
            _encode_video(
                tx.stage(meta.video_file(row, key)),
                ep.images[key.removeprefix(IMAGE_PREFIX)],
                fps,
                self.cfg.codec,
            )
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

    def _rewrite(self, tx: _Transaction, meta: _Meta, keep: list[int]) -> None:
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
            for key, s in _column_stats(t, meta.features).items():
                for stat, v in s.items():
                    row[f"stats/{key}/{stat}"] = v.tolist()
            row |= {
                "episode_index": new_i,
                "dataset_from_index": index_from,
                "dataset_to_index": index_from + len(t),
            }
            tables.append(t)
            index_from += len(t)
        loc, batch, size = (0, -1), [], 0.0
        limit = info["data_files_size_in_mb"] * _MB
        for row, t in zip(rows, tables, strict=True):
            if batch and size + t.estimated_size() > limit:
                pl.concat(batch).write_parquet(
                    tx.stage(DATA_PATH.format(chunk_index=loc[0], file_index=loc[1]))
                )
                batch, size = [], 0.0
            if not batch:
                loc = _next_loc(loc, chunks)
            batch.append(t)
            size += t.estimated_size()
            row["data/chunk_index"], row["data/file_index"] = loc
        if batch:
            pl.concat(batch).write_parquet(tx.stage(DATA_PATH.format(chunk_index=loc[0], file_index=loc[1])))
        # videos: lossless remux of each episode's packets
        for key in _video_keys(meta.features):
            packer = _VideoPacker(key, info["video_files_size_in_mb"] * _MB, chunks, fps, tx.stage)
            opened: dict[str, av.container.InputContainer] = {}
            try:
                for row in rows:
                    path = meta.video_file(row, key)
                    if path not in opened:
                        opened[path] = av.open(str(self.root / path))
                    first = _frame_of(row[f"videos/{key}/from_timestamp"], fps)
                    chunk, file, start = packer.add(opened[path], first, row["length"])
                    row |= {
                        f"videos/{key}/chunk_index": chunk,
                        f"videos/{key}/file_index": file,
                        f"videos/{key}/from_timestamp": start / fps,
                        f"videos/{key}/to_timestamp": (start + row["length"]) / fps,
                    }
            finally:
                packer.close()
                for c in opened.values():
                    c.close()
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
        if (self.root / _TRACT).is_dir():
            with _locked(self.root):
                meta = _Meta.load(self.root)
        else:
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
        first = _frame_of(row[f"videos/{key}/from_timestamp"], self.fps)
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
