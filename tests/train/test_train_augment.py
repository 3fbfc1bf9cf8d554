"""Random-shift augmentation: a pure translation with repeated borders, one draw per sequence view."""

from __future__ import annotations

import itertools

import pytest
import torch

from tract_core.train.augment import random_shift
from tract_core.train.config import TrainConfig, default_train_config


def _shifted(img: torch.Tensor, dy: int, dx: int) -> torch.Tensor:
    h, w = img.shape[-2:]
    rows = (torch.arange(h) + dy).clamp(0, h - 1)
    cols = (torch.arange(w) + dx).clamp(0, w - 1)
    return img[..., rows, :][..., cols]


def test_each_sequence_view_is_one_translation_held_over_the_sequence() -> None:
    x = torch.randint(0, 256, (4, 3, 2, 3, 12, 12), dtype=torch.uint8)
    y = random_shift(x, 3, torch.Generator().manual_seed(1))
    assert y.shape == x.shape and y.dtype == torch.uint8
    seen = set()
    for b, v in itertools.product(range(4), range(2)):
        # the whole [L, 3, h, w] stack of a view must match one (dy, dx): the same shift on every tick
        match = [
            s
            for s in itertools.product(range(-3, 4), repeat=2)
            if torch.equal(_shifted(x[b, :, v], *s), y[b, :, v])
        ]
        assert len(match) == 1
        seen.add(match[0])
    assert len(seen) > 1  # the draws differ between sequences and views


def test_zero_pixels_is_the_identity_and_a_seed_repeats_the_draw() -> None:
    x = torch.randint(0, 256, (2, 1, 3, 3, 16, 16), dtype=torch.uint8)
    assert random_shift(x, 0) is x
    a = random_shift(x, 4, torch.Generator().manual_seed(7))
    b = random_shift(x, 4, torch.Generator().manual_seed(7))
    assert torch.equal(a, b) and not torch.equal(a, x)


def test_the_train_config_refuses_a_negative_shift_and_round_trips_it() -> None:
    cfg = default_train_config("act")
    assert TrainConfig.from_dict(cfg.to_dict()).shift_pixels == cfg.shift_pixels == 4
    with pytest.raises(ValueError, match="shift_pixels"):
        TrainConfig.from_dict({**cfg.to_dict(), "shift_pixels": -1})
