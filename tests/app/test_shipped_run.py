"""`tract serve` with no flags: its default run (the shipped T_F on its default seed) finishes the task."""

from __future__ import annotations

import argparse
import time

import pytest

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
        deadline = time.monotonic() + 600.0  # a 60 s trial at MAX speed, with room for a loaded machine
        while s.status.state is not State.ENDED:
            assert time.monotonic() < deadline, f"the run did not end: {s.status}"
            time.sleep(0.2)
        v = s.status.verdict
        assert v is not None, s.status
        assert v.success, v.summary()
        assert v.seated and v.wipe_completion >= 90.0
    finally:
        s.close()
