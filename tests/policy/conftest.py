"""Fixtures of the policy tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch
from policy_helpers import tiny_config

from tract_core.policy.synthetic import synthetic_dataset


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    """Small kernels on a shared 2-core box run far faster on one thread than on two contended ones."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def toy_data():
    """(WindowDataset, tiny config with stats) over two toy episodes, one with the P4 -> P2 re-wipe."""
    return synthetic_dataset(tiny_config("tract"), episodes=2, length=60, seed=0)
