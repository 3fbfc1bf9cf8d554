"""`tract bench soak` end to end, shortened (slow: a real `tract serve` process for ~40 s)."""

from __future__ import annotations

import argparse

import pytest

from app.soak import POLLS, bench_soak


@pytest.mark.slow
def test_a_short_soak_reports_memory_and_no_server_error() -> None:
    out = bench_soak(argparse.Namespace(minutes=0.4))
    assert 0 < out["rss_mb"]["after_first_minute"] <= out["rss_mb"]["peak"]
    assert set(out["responses"]) == set(POLLS)
    assert all(sum(c.values()) > 0 for c in out["responses"].values())
    assert out["server_errors"] == 0
    assert out["websocket"]["messages"] > 0
    assert out["sigterm"]["children_left"] == []
