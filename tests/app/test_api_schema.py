"""Schemathesis over the whole API of ``tract serve`` (dashboard, teleop and review routes), every
check, with ``tests/app/schemathesis.toml``.

Quick (default suite): the real stack (uvicorn, viser, the session on the real ControlLoop and
WipeEnv with the stand-in policy) over HTTP, a few positive and negative examples per operation,
the same ones on every run (random draws found `{"seed": true}` accepted as seed 1, and then a
3.0 refused, only now and then).
Operations that start a run or a viewer are bounded, not skipped: ``schemathesis.toml`` gives them
3 examples, and every run of this stack ends after :data:`EPISODE` ticks, so that a step or resume
of up to 900 ticks stays short. Slow: the ``schemathesis run --checks all`` command line against a
real ``tract serve`` process with the shipped checkpoints.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.config import SchemathesisConfig
from standin_loop import make_stack, stand_in_factory
from test_review_data import make_review_dirs

from app.rerun_viewer import free_port
from app.soak import wait_until_serving

ROOT = Path(__file__).resolve().parents[2]
CONFIG = Path(__file__).with_name("schemathesis.toml")
EPISODE = 60  # [ticks] every run of the fuzzed stack ends here
TIMEOUT = 300  # [s] per request: a start builds a loop (env, renderer), slow on a loaded machine
QUICK = 5  # examples per operation at most (schemathesis.toml sets 3 for those that start runs)


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    root = tmp_path_factory.mktemp("api")
    make_review_dirs(root)  # results/ with an eval run, recordings/ with a dashboard run: the stack's dirs
    stack = make_stack(root, factory=stand_in_factory(time_limit=EPISODE))
    try:
        config = SchemathesisConfig.from_path(CONFIG)
        schema = schemathesis.openapi.from_url(f"{stack.url}/openapi.json", config=config, timeout=TIMEOUT)
        yield schema, [op.ok() for op in schema.get_all_operations()], stack.url
    finally:
        stack.close()


def test_every_error_is_documented_as_one_line(api):
    """No FastAPI HTTPValidationError left: every 4xx and 5xx of every operation is an ErrorOut, 422
    is documented wherever there is input, 400 and 413 wherever there is a body."""
    _, operations, _ = api
    assert len(operations) == 45
    for op in operations:
        responses = op.definition.raw["responses"]
        errors = {c: r for c, r in responses.items() if c.startswith(("4", "5"))}
        if op.definition.raw.get("parameters") or "requestBody" in op.definition.raw:
            assert "422" in errors, op.label
        if "requestBody" in op.definition.raw:
            assert {"400", "413"} <= set(errors), op.label
        for r in errors.values():
            assert r["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/ErrorOut"}


@pytest.mark.parametrize(
    ("path", "allow"),
    [("/api/teleop/timeline", "GET, PUT"), ("/api/review/trials/0123456789abcdef/annotations", "GET, POST")],
)
def test_a_405_names_every_method_of_the_path(api, path, allow):
    r = httpx.request("TRACE", api[2] + path, timeout=TIMEOUT)
    assert r.status_code == 405 and r.headers["allow"] == allow
    assert r.json() == {"detail": "Method Not Allowed"}


@pytest.mark.parametrize(
    ("method", "path", "body", "words"),
    [
        ("POST", "/api/session/step", {"n": 0}, "n: Input should be greater than or equal to 1"),
        ("POST", "/api/teleop/label", {"event": "next", "phase": 1}, "Extra inputs are not permitted"),
        ("POST", "/api/teleop/label", {}, "Field required"),
        ("GET", "/api/review/trials/xyz", None, "trial_id: String should match pattern"),
    ],
)
def test_a_422_is_one_line_on_every_router(api, method, path, body, words):
    r = httpx.request(method, api[2] + path, json=body, timeout=TIMEOUT)
    assert r.status_code == 422 and isinstance(r.json()["detail"], str) and words in r.json()["detail"]


def test_no_check_fails(api):
    schema, operations, _ = api
    for op in operations:
        examples = min(schema.config.generation_for(operation=op).max_examples or QUICK, QUICK)
        strategies = [op.as_strategy(mode) for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)]

        @given(case=st.one_of(strategies))
        @settings(
            max_examples=examples,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            database=None,
            derandomize=True,  # the same examples on every run, so CI is reproducible
        )
        def fuzz(case):
            case.call_and_validate(timeout=TIMEOUT)  # every check schemathesis.toml leaves on: all

        fuzz()


@pytest.mark.slow
def test_schemathesis_cli_against_tract_serve(tmp_path):
    """``schemathesis run --checks all`` reports no failure against a real ``tract serve``."""
    port, viser = free_port(), free_port()
    dirs = [f"--{d}={tmp_path / d}" for d in ("recordings", "results", "datasets")]
    serve = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tract_core.cli",
            "serve",
            "--no-autostart",
            f"--port={port}",
            f"--viser-port={viser}",
            *dirs,
        ],
        cwd=tmp_path,
        env=os.environ | {"PYTHONPATH": str(ROOT)},
    )
    try:
        url = f"http://127.0.0.1:{port}"
        wait_until_serving(url, serve)
        cli = Path(sys.executable).with_name("schemathesis")
        limits = ["--request-timeout", str(TIMEOUT), "--max-response-time", str(TIMEOUT)]
        checks = ["--checks", "all", "-n", "20", "--seed", "0", *limits]
        run = subprocess.run(
            [str(cli), "--config-file", str(CONFIG), "run", f"{url}/openapi.json", *checks],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=1800,
        )
        assert run.returncode == 0, run.stdout[-6000:]
    finally:
        serve.terminate()
        serve.wait(timeout=60)
