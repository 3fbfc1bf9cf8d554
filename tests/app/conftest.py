"""Dashboard fixtures: a session and a full stack on free loopback ports, both on the stand-in loop."""

from __future__ import annotations

import pytest
from standin_loop import make_stack, stand_in_factory

from app.session import Session, SessionConfig


@pytest.fixture
def session(tmp_path):
    s = Session(stand_in_factory(), SessionConfig(recordings=tmp_path / "recordings"))
    yield s
    s.close()


@pytest.fixture
def stack(tmp_path):
    s = make_stack(tmp_path)
    yield s
    s.close()
