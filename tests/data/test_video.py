"""PyAV video: encode/decode round trip, exact seeking, lossless size-limited remux."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from synthetic_demo import VIDEO_MAE, frames

from tract_core.data.video import VideoCodec, VideoPacker, decode_video, encode_video

FPS = 30


def _encode(path: Path, seed: int, T: int) -> np.ndarray:
    video = frames(np.random.default_rng(seed), T, 64)
    encode_video(path, video, FPS, VideoCodec())
    return video


def test_round_trip_and_seek_into_the_middle(tmp_path: Path) -> None:
    video = _encode(tmp_path / "a.mp4", 0, 70)
    full = decode_video(tmp_path / "a.mp4", 0, 70, FPS)
    assert full.shape == video.shape and full.dtype == np.uint8
    assert np.abs(full.astype(int) - video).mean() < VIDEO_MAE
    # frames 37..52 start between key frames (g = 30): the seek must land exactly on frame 37
    np.testing.assert_array_equal(decode_video(tmp_path / "a.mp4", 37, 16, FPS), full[37:53])
    with pytest.raises(RuntimeError, match="decoded 10 of 20"):
        decode_video(tmp_path / "a.mp4", 60, 20, FPS)


def test_packer_remuxes_losslessly_within_the_size_limit(tmp_path: Path) -> None:
    lengths = (25, 40, 31)
    sources = [tmp_path / f"src{i}.mp4" for i in range(len(lengths))]
    for i, (src, T) in enumerate(zip(sources, lengths, strict=True)):
        _encode(src, i, T)
    sizes = [src.stat().st_size for src in sources]
    limit = sizes[0] + sizes[1]  # packet bytes are below file bytes: the first two segments share a file
    outputs: list[Path] = []

    def new_file(k: int) -> Path:
        assert k == len(outputs)
        outputs.append(tmp_path / f"out{k}.mp4")
        return outputs[-1]

    with VideoPacker(limit, FPS, new_file) as packer:
        placed = [packer.add(src, 0, T) for src, T in zip(sources, lengths, strict=True)]
    assert placed == [(0, 0), (0, lengths[0]), (1, 0)]
    for (k, start), src, T in zip(placed, sources, lengths, strict=True):
        # packets are copied, not re-encoded: the remuxed frames decode to exactly the same pixels
        np.testing.assert_array_equal(decode_video(outputs[k], start, T, FPS), decode_video(src, 0, T, FPS))
    assert all(out.stat().st_size <= limit for out in outputs)


def test_packer_refuses_a_segment_that_does_not_start_on_a_key_frame(tmp_path: Path) -> None:
    _encode(tmp_path / "a.mp4", 0, 40)
    with (
        VideoPacker(1e9, FPS, lambda k: tmp_path / f"out{k}.mp4") as packer,
        pytest.raises(RuntimeError, match="not a key-frame-aligned run"),
    ):
        packer.add(tmp_path / "a.mp4", 5, 10)
