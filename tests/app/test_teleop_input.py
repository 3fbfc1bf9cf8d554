"""The teleop input table and the click ray's plane intersection, on known rays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.teleop_input import MOVES, SHORTCUTS, move_delta, ray_plane, shortcuts_markdown

DOCS = Path(__file__).resolve().parents[2] / "docs" / "teleop.md"


def test_a_ray_meets_the_horizontal_plane_where_the_line_does():
    hit = ray_plane((1.0, -1.0, 1.0), (-0.5, 1.0, -1.0), z=0.2)  # s = 0.8
    np.testing.assert_allclose(hit, (0.6, -0.2, 0.2))
    np.testing.assert_allclose(ray_plane((0.0, 0.0, 2.0), (0.0, 0.0, -4.0), z=0.5), (0.0, 0.0, 0.5))
    below = ray_plane((0.5, 0.0, -1.0), (0.0, 1.0, 1.0), z=0.0)  # from below, looking up at it
    np.testing.assert_allclose(below, (0.5, 1.0, 0.0))


@pytest.mark.parametrize(
    ("origin", "direction"),
    [
        ((1.0, 0.0, 1.0), (0.0, 0.3, 1.0)),  # points up, away from a plane below it
        ((1.0, 0.0, 1.0), (1.0, 0.0, 0.0)),  # horizontal: parallel to the plane
        ((1.0, 0.0, 0.2), (0.0, 0.0, -1.0)),  # starts on the plane: no forward hit
    ],
)
def test_a_ray_that_misses_the_plane_gives_none(origin, direction):
    assert ray_plane(origin, direction, z=0.2) is None


def test_the_shortcut_table():
    keys = [s.key for s in SHORTCUTS]
    assert len(set(keys)) == len(keys)  # one action per key
    assert not set(keys) & set("WASDQE")  # the camera's keys stay the camera's
    assert MOVES == {"+x": "I", "-x": "K", "+y": "J", "-y": "L", "+z": "U", "-z": "M"}
    np.testing.assert_allclose(move_delta("-y", 0.005), (0.0, -0.005, 0.0))
    np.testing.assert_allclose(move_delta("+z", 0.02), (0.0, 0.0, 0.02))
    wanted = {"gripper", "next", "rewipe", "record", "stop", "save", "discard", "run"}
    assert wanted <= {s.action for s in SHORTCUTS}
    assert shortcuts_markdown() in DOCS.read_text()  # the docs list the table as the panel does
