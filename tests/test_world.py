"""The MuJoCo-free names of the world agree with the simulator's, and parse as the CLIs need."""

from __future__ import annotations

import pytest

from tract_core.errors import UsageError
from tract_core.world import BENCHMARK, CAMERAS, SCENES, declaration, parse_scene


def test_the_simulator_is_the_world_it_names():
    from tract_core.sim import env

    assert (env.BENCHMARK, env.CAMERAS, env.SCENES) == (BENCHMARK, CAMERAS, SCENES)


def test_parse_scene():
    assert [parse_scene(s) for s in SCENES] == list(SCENES)
    with pytest.raises(UsageError, match="--scene must be fixed or randomized, got 'Fixed'"):
        parse_scene("Fixed")


def test_declaration_lists_each_scene_once():
    world = declaration(["randomized", "fixed", "fixed"], ("wrist", "external"))
    assert world == {"benchmark": BENCHMARK, "scenes": list(SCENES), "cameras": ["wrist", "external"]}
