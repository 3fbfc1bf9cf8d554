"""The review's frames: the image views of a recording (file or live recorder), cached."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from app.review_catalog import LiveRecording
from tract_core.rerun_log import SentImages


@dataclass(frozen=True)
class View:
    ticks: np.ndarray  # int[N], increasing
    times: np.ndarray  # float[N] sim time [s]
    offsets: np.ndarray  # int[N+1] into data
    data: bytes  # the N encoded images back to back
    media_type: str

    @property
    def duration_s(self) -> float:
        """Time of the last image plus one logging interval."""
        dt = float(np.median(np.diff(self.times))) if len(self.times) > 1 else 0.0
        return float(self.times[-1]) + dt

    def at(self, tick: int) -> bytes | None:
        """The latest image logged at or before ``tick``."""
        i = int(np.searchsorted(self.ticks, tick, side="right")) - 1
        return None if i < 0 else self.data[self.offsets[i] : self.offsets[i + 1]]


def read_views(path: Path) -> dict[str, View]:
    """Every image entity of a recording (``camera/<name>`` first, then ``board``), by view name.

    One query over all of them: :func:`read_series` would re-read the file once per entity.
    """
    from rerun.chunk import RrdReader  # needs datafusion (rerun-sdk[catalog])

    store = RrdReader(str(path)).stream().collect()
    cols = store.schema().component_columns()
    entities = {c.entity_path for c in cols if c.archetype.endswith("EncodedImage") and not c.is_static}
    ordered = _view_order(entities)
    if not ordered:
        return {}
    df = store.reader(index="tick", contents=ordered).to_polars().sort("tick")
    views = {}
    for entity in ordered:
        rows = df.filter(pl.col(f"{entity}:EncodedImage:blob").is_not_null())
        blobs = rows[f"{entity}:EncodedImage:blob"].list.first()
        data = blobs.explode().to_numpy().astype(np.uint8).tobytes()
        offsets = np.concatenate([[0], np.cumsum(blobs.list.len().to_numpy(), dtype=np.int64)])
        times = rows["sim_time"].dt.total_nanoseconds().to_numpy() / 1e9
        media = rows[f"{entity}:EncodedImage:media_type"].list.first()[0]
        views[_view_name(entity)] = View(rows["tick"].to_numpy(), times, offsets, data, media)
    return views


def sent_views(sent: dict[str, SentImages]) -> dict[str, View]:
    """:func:`read_views` of a live recording, from what its recorder has sent: the same views, with
    no read of the file."""
    by_path = {"/" + entity.strip("/"): images for entity, images in sent.items()}
    views = {}
    for entity in _view_order(set(by_path)):
        images = by_path[entity]
        offsets = np.concatenate([[0], np.cumsum([len(b) for b in images.blobs], dtype=np.int64)])
        views[_view_name(entity)] = View(
            images.ticks, images.times_ns / 1e9, offsets, b"".join(images.blobs), images.media_type
        )
    return views


def _view_order(entities: set[str]) -> list[str]:
    cams = sorted(e for e in entities if e.startswith("/camera/"))
    return cams + sorted(entities - set(cams))


def _view_name(entity: str) -> str:
    return entity.strip("/").removeprefix("camera/")


class FrameCache:
    """Decoded recordings, least recently used first out. A finished recording is decoded once (per
    mtime); the live one is built from its recorder's images each time more were sent, never read
    back from the file."""

    def __init__(self, size: int = 4, live: LiveRecording | None = None) -> None:
        self.size, self.live = size, live
        self._items: OrderedDict[tuple[Path, str, int], dict[str, View]] = OrderedDict()
        self._lock = threading.Lock()

    def views(self, path: Path) -> dict[str, View]:
        recorder = self.live(path) if self.live is not None else None
        if recorder is not None:
            sent = recorder.sent_images()
            return self._get(
                (path, "live", sum(len(s.ticks) for s in sent.values())), lambda: sent_views(sent)
            )
        return self._get((path, "file", path.stat().st_mtime_ns), lambda: read_views(path))

    def _get(self, key: tuple[Path, str, int], make: Callable[[], dict[str, View]]) -> dict[str, View]:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        views = make()
        with self._lock:
            self._items[key] = views
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return views
