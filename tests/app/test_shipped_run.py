"""`tract serve` with no flags: its default run (the shipped T_F on its default seed) finishes the task."""

from __future__ import annotations

import argparse

import pytest
from polling import wait_for

from app import cli
from app.loops import Catalog, control_loop_factory
from app.session import RunConfig, Session, SessionConfig, Speed, State


@pytest.mark.slow
def test_the_default_serve_run_ends_with_a_success_verdict(tmp_path):
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    args = parser.parse_args([])
    run = RunConfig(args.variant, None, args.seed, args.friction, args.scene)
    s = Session(control_loop_factory(Catalog()), SessionConfig(recordings=tmp_path, record=False))
    try:
        s.set_speed(Speed.MAX)
        s.start(run)
        # a 60 s trial at MAX speed, with room for a loaded machine
        wait_for(lambda: s.status.state is State.ENDED, timeout=600.0, what="the end of the run")
        v = s.status.verdict
        assert v is not None, s.status
        assert v.success, v.summary()
        assert v.seated and v.wipe_completion >= 90.0
    finally:
        s.close()
