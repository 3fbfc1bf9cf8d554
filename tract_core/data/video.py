"""MP4 video through PyAV: encode an episode, decode a frame range, remux segments without re-encoding.

Every episode is encoded on its own, so it starts on a key frame; merging or dropping episodes later
is then a lossless packet remux (:class:`VideoPacker`, the way LeRobot concatenates its video
files), and no frame is ever encoded twice. Frame k sits at pts = k / fps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np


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

    @property
    def canonical_name(self) -> str:
        """FFmpeg's name of the coded format, e.g. "vp9" for the libvpx-vp9 encoder."""
        return av.codec.Codec(self.name, "w").canonical_name


def frame_of(t: Fraction | float, fps: int) -> int:
    """Index of the frame shown at time ``t`` [s]."""
    return round(t * fps)


def encode_video(path: Path, frames: np.ndarray, fps: int, codec: VideoCodec) -> None:
    """Write uint8[T, H, W, 3] RGB frames to a new MP4 at ``path``."""
    with av.open(str(path), "w", format="mp4") as out:
        stream = out.add_stream(codec.name, rate=fps)
        stream.height, stream.width = frames.shape[1:3]
        stream.pix_fmt = codec.pix_fmt
        stream.options = dict(codec.options)
        for f in frames:
            out.mux(stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")))
        out.mux(stream.encode())


def _seek(src: av.container.InputContainer, first: int, fps: int) -> av.VideoStream:
    """Seek the video stream to the last key frame at or before frame ``first``."""
    stream = src.streams.video[0]
    src.seek(round(Fraction(first, fps) / stream.time_base), stream=stream)
    return stream


def decode_video(path: str | Path, first: int, n: int, fps: int) -> np.ndarray:
    """Frames [first, first + n) of an MP4 as uint8[n, H, W, 3] RGB."""
    with av.open(str(path)) as src:
        out = []
        for frame in src.decode(_seek(src, first, fps)):
            if frame_of(frame.pts * frame.time_base, fps) >= first:
                out.append(frame.to_ndarray(format="rgb24"))
            if len(out) == n:
                break
    if len(out) != n:
        raise RuntimeError(f"{path}: decoded {len(out)} of {n} frames from frame {first}")
    return np.stack(out)


def _segment_packets(src: av.container.InputContainer, first: int, n: int, fps: int) -> list[av.Packet]:
    """The n packets of frames [first, first + n); the first must be a key frame."""
    packets, frames = [], []
    for p in src.demux(_seek(src, first, fps)):
        if p.pts is None:
            continue
        k = frame_of(p.pts * p.time_base, fps)
        if k >= first + n:
            break
        if k >= first:
            packets.append(p)
            frames.append(k)
    if frames != list(range(first, first + n)) or not packets[0].is_keyframe:
        raise RuntimeError(f"{src.name}: frames {first}..{first + n} are not a key-frame-aligned run")
    return packets


class VideoPacker:
    """Remuxes key-frame-aligned segments, in order, into new MP4s of at most ``limit`` bytes each.

    ``new_file(k)`` gives the path of the k-th output file. A file takes segments until the next
    one would push it over ``limit``, so an oversized segment gets a file of its own.
    """

    def __init__(self, limit: float, fps: int, new_file: Callable[[int], Path]) -> None:
        self.limit, self.fps, self.new_file = limit, fps, new_file
        self._inputs: dict[Path, av.container.InputContainer] = {}
        self._out: av.container.OutputContainer | None = None
        self._stream: av.VideoStream | None = None
        self._file, self._frames, self._bytes = -1, 0, 0

    def add(self, path: Path, first: int, n: int) -> tuple[int, int]:
        """Append frames [first, first + n) of the MP4 at ``path``; returns (file k, first frame in it)."""
        if path not in self._inputs:
            self._inputs[path] = av.open(str(path))
        src = self._inputs[path]
        packets = _segment_packets(src, first, n, self.fps)
        size = sum(p.size for p in packets)
        if self._out is not None and self._bytes + size > self.limit:
            self._close_output()
        if self._out is None:
            self._file += 1
            self._out = av.open(str(self.new_file(self._file)), "w", format="mp4")
            self._stream = self._out.add_stream_from_template(src.streams.video[0])
            self._frames = self._bytes = 0
        start = self._frames
        for k, p in enumerate(packets):
            p.pts = p.dts = round(Fraction(start + k, self.fps) / p.time_base)
            p.stream = self._stream
            self._out.mux(p)
        self._frames += n
        self._bytes += size
        return self._file, start

    def _close_output(self) -> None:
        if self._out is not None:
            self._out.close()
        self._out = None

    def close(self) -> None:
        """Finish the current output file and close every input."""
        self._close_output()
        for src in self._inputs.values():
            src.close()
        self._inputs.clear()

    def __enter__(self) -> VideoPacker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
