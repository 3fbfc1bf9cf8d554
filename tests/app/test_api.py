"""The JSON API of the real app: validation, session control, recordings, results, rerun viewer."""

from __future__ import annotations

import json
import os
import re
import socket
import threading
import time
import urllib.request

import httpx
import psutil
import pytest
from fastapi.testclient import TestClient
from polling import wait_for
from standin_loop import stand_in_factory
from test_review_data import serve

from app.loops import Catalog, control_loop_factory
from app.server import ResetIn, StepIn, create_app
from app.session import Session, SessionConfig


@pytest.fixture
def client(session, tmp_path):
    app = create_app(
        session,
        Catalog(dirs=(tmp_path / "checkpoints",)),
        viser_port=8080,
        recordings=session.config.recordings,
        results=tmp_path / "results",
    )
    with TestClient(app) as c:
        yield c
    app.state.viewer.close()


def test_openapi_documents_every_endpoint(client):
    paths = client.get("/openapi.json").json()["paths"]
    for p in (
        "/api/session",
        "/api/session/start",
        "/api/session/pause",
        "/api/session/resume",
        "/api/session/step",
        "/api/session/reset",
        "/api/session/speed",
        "/api/telemetry/latest",
        "/api/variants",
        "/api/checkpoints",
        "/api/recordings",
        "/api/recordings/{name}/viewer",
        "/api/results/latest",
    ):
        assert p in paths, p
    schema = client.get("/openapi.json").json()["components"]["schemas"]
    assert schema["Variant"]["enum"] == ["A0", "A1", "TP", "TU", "TR", "TF"]
    assert client.get("/").status_code == 200 and "viser" in client.get("/").text


@pytest.mark.parametrize(
    ("method", "path", "body", "status", "words"),
    [
        ("post", "/api/session/start", {"variant": "T9"}, 422, "variant"),
        ("post", "/api/session/start", {"seed": -1}, 422, "seed"),
        ("post", "/api/session/start", {"seed": "zero"}, 422, "seed"),
        ("post", "/api/session/reset", {"seed": True}, 422, "seed"),  # not seed 1
        ("post", "/api/session/start", {"paused": 1}, 422, "paused"),
        ("post", "/api/session/step", {"n": True}, 422, "n"),
        ("post", "/api/session/start", {"friction": "icy"}, 422, "friction"),
        ("post", "/api/session/start", {"scene": "tilted"}, 422, "scene"),
        ("post", "/api/session/reset", {"scene": "tilted"}, 422, "scene"),
        ("post", "/api/session/start", {"speed": "max"}, 422, "speed"),  # unknown field
        ("post", "/api/session/start", {"checkpoint": "../../etc"}, 422, "checkpoint"),
        ("post", "/api/session/start", {"checkpoint": "nope"}, 400, "unknown checkpoint"),
        ("post", "/api/session/step", {"n": 0}, 422, "n"),
        ("post", "/api/session/step", {"n": 1}, 409, "paused"),
        ("put", "/api/session/speed", {"speed": "warp"}, 422, "speed"),
        ("post", "/api/recordings/..%2Fpyproject.toml/viewer", None, 404, "not found"),
        ("get", "/api/recordings/..pyproject.toml", None, 404, "no recording"),
        ("get", "/api/recordings/missing.rrd", None, 404, "no recording"),
    ],
)
def test_bad_input_gets_a_clear_4xx(client, method, path, body, status, words):
    r = client.request(method.upper(), path, json=body)
    assert r.status_code == status, r.text
    assert words in r.json()["detail"]


def test_integers_are_json_schema_integers():
    """3.0 is the integer 3 in JSON Schema and so here; true and "3" are not integers."""
    assert ResetIn.model_validate({"seed": 3.0}).seed == 3 and StepIn.model_validate({"n": 2.0}).n == 2
    for bad in (True, "3", 3.5, float("inf")):
        with pytest.raises(ValueError):
            ResetIn.model_validate({"seed": bad})


def test_no_result_yet_is_null_not_an_error(client):
    r = client.get("/api/results/latest")
    assert r.status_code == 200 and r.json() is None


def test_docs_and_favicon_are_served_from_this_machine(client):
    """/docs and /redoc load their scripts and styles from this server, never a CDN."""
    for page in ("/docs", "/redoc"):
        html = client.get(page).text
        assets = re.findall(r'(?:src|href)="([^"]+)"', html)
        assert assets, html
        for url in assets:
            assert url.startswith("/"), (page, url)
            assert client.get(url).status_code == 200, url
        assert "https://" not in html and "fonts.googleapis" not in html, page
    assert "validatorUrl" in client.get("/docs").text  # no badge asking validator.swagger.io
    icon = client.get("/favicon.ico")
    assert icon.status_code == 200 and icon.headers["content-type"].startswith("image/svg")


def test_malformed_json_is_422(client):
    r = client.post("/api/session/start", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_session_control_and_telemetry(client):
    assert client.get("/api/telemetry/latest").json() is None
    st = client.post("/api/session/start", json={"variant": "TF", "seed": 5, "paused": True}).json()
    assert (st["state"], st["tick"], st["seed"]) == ("paused", -1, 5)
    st = client.post("/api/session/step", json={"n": 3}).json()
    assert st["tick"] == 2
    t = client.get("/api/telemetry/latest").json()
    assert t["tick"] == 2 and t["variant"] == "TF" and len(t["gamma"]) == 30
    assert t["scalars"]["accepted_phase"] == 0 and 0.0 <= t["scalars"]["s"] <= 1.0
    assert client.put("/api/session/speed", json={"speed": "max"}).json()["speed"] == "max"
    assert client.post("/api/session/resume").json()["state"] == "running"
    assert client.post("/api/session/resume").status_code == 409
    assert client.post("/api/session/pause").json()["state"] == "paused"
    st = client.post("/api/session/reset", json={"variant": "A0"}).json()
    assert (st["state"], st["variant"], st["seed"], st["tick"]) == ("paused", "A0", 5, -1)
    client.post("/api/session/step", json={"n": 2})
    t = client.get("/api/telemetry/latest").json()
    assert t["gamma"] is None and t["scalars"]["accepted_phase"] is None  # ACT has no phase, no route


def test_the_scene_is_a_run_setting(client):
    st = client.post("/api/session/start", json={"scene": "randomized", "paused": True}).json()
    assert (st["state"], st["scene"]) == ("paused", "randomized")
    assert client.post("/api/session/start", json={"paused": True}).json()["scene"] == "randomized"
    assert client.post("/api/session/reset", json={"seed": 2}).json()["scene"] == "randomized"
    assert client.post("/api/session/reset", json={"scene": "fixed"}).json()["scene"] == "fixed"
    assert client.get("/api/session").json()["scene"] == "fixed"


def test_recordings_results_and_rerun_viewer(client, tmp_path):
    client.post("/api/session/start", json={"paused": True})
    client.post("/api/session/step", json={"n": 5})
    name = client.get("/api/session").json()["recording"]
    client.post("/api/session/reset")  # closes that recording
    listed = [r["name"] for r in client.get("/api/recordings").json()]
    assert name in listed
    assert client.get(f"/api/recordings/{name}").content[:4] == b"RRF2"  # rerun's file magic
    v = client.post(f"/api/recordings/{name}/viewer").json()
    assert v["url"].startswith("http://127.0.0.1:")
    with urllib.request.urlopen(v["url"], timeout=10) as page:
        assert page.status == 200 and b"rerun" in page.read().lower()
    viewer = psutil.Process(client.app.state.viewer._proc.pid)
    assert {c.laddr.ip for c in viewer.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN} == {
        "127.0.0.1"
    }
    client.app.state.viewer.close()
    assert not viewer.is_running()  # the server process itself, not a wrapper that orphans it

    results = tmp_path / "results"
    results.mkdir()
    (results / "old.json").write_text(json.dumps({"table": "old"}))
    time.sleep(0.05)
    (results / "table1.json").write_text(json.dumps({"TF": {"success": "10/10"}}))
    r = client.get("/api/results/latest").json()
    assert r["name"] == "table1.json" and r["content"]["TF"]["success"] == "10/10"


def test_real_factory_without_checkpoints_refuses_with_reason(tmp_path):
    catalog = Catalog(dirs=(tmp_path / "none",))
    s = Session(control_loop_factory(catalog), SessionConfig(recordings=tmp_path))
    try:
        app = create_app(s, catalog, viser_port=8080, recordings=tmp_path, results=tmp_path)
        with TestClient(app) as c:
            r = c.post("/api/session/start", json={"variant": "TF"})
            assert r.status_code == 400 and "no tract checkpoint" in r.json()["detail"]
            st = c.get("/api/session").json()
            assert st["state"] == "failed" and "no tract checkpoint" in st["reason"]
    finally:
        s.close()


def test_symlinks_out_of_their_folder_serve_nothing(client, session, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    secret = outside / "secret.json"
    secret.write_text(json.dumps({"password": "hunter2"}))
    recordings, results = session.config.recordings, tmp_path / "results"
    recordings.mkdir(parents=True, exist_ok=True)
    results.mkdir()
    (recordings / "passwd.rrd").symlink_to(secret)
    (recordings / "inner.rrd").symlink_to(recordings / "passwd.rrd")  # a link to a link out
    (results / "leak.json").symlink_to(secret)
    (results / "sub").symlink_to(outside)  # a directory link: rglob walks into it
    (results / "table1.json").write_text(json.dumps({"table": "real"}))
    os.utime(results / "table1.json", (1, 1))  # older than the secret: only the check keeps it out

    assert client.get("/api/recordings").json() == []
    for name in ("passwd.rrd", "inner.rrd"):
        assert client.get(f"/api/recordings/{name}").status_code == 404
        assert client.post(f"/api/recordings/{name}/viewer").status_code == 404
    assert client.app.state.viewer.recording is None
    assert client.get("/api/results").json() == ["table1.json"]
    r = client.get("/api/results/latest")
    assert r.json()["content"] == {"table": "real"} and "hunter2" not in r.text


def test_a_symlink_inside_the_folder_is_served(client, session):
    recordings = session.config.recordings
    recordings.mkdir(parents=True, exist_ok=True)
    (recordings / "real.rrd").write_bytes(b"RRF2 and more")
    (recordings / "alias.rrd").symlink_to("real.rrd")
    assert {r["name"] for r in client.get("/api/recordings").json()} == {"real.rrd", "alias.rrd"}
    assert client.get("/api/recordings/alias.rrd").content == b"RRF2 and more"


def test_a_half_written_result_is_skipped(client, tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    (results / "table1.json").write_text(json.dumps({"table": "done"}))
    os.utime(results / "table1.json", (1, 1))
    (results / "protocol.json").write_text('{"command": "tract eval", "con')  # being written
    (results / "scalar.json").write_text("3")  # JSON, but not a result document
    os.utime(results / "scalar.json", (2, 2))
    r = client.get("/api/results/latest")
    assert r.status_code == 200 and r.json()["name"] == "table1.json"
    assert set(client.get("/api/results").json()) == {"protocol.json", "scalar.json", "table1.json"}


@pytest.mark.parametrize(
    ("config", "words"),
    [
        ("{not json", "config.json is not valid JSON"),
        ("[1, 2]", "config.json must hold a JSON object"),
        ('{"policy": {"hidden": 64}}', "config.json declares no policy arch"),
        (b"\xff\xfe binary", "config.json cannot be read"),
    ],
)
def test_a_broken_checkpoint_config_is_named_with_what_is_wrong(client, tmp_path, config, words):
    ckpt = tmp_path / "checkpoints" / "broken"
    ckpt.mkdir(parents=True)
    (ckpt / "model.safetensors").write_bytes(b"")
    write = (
        (ckpt / "config.json").write_bytes if isinstance(config, bytes) else (ckpt / "config.json").write_text
    )
    write(config)
    r = client.post("/api/session/start", json={"checkpoint": "broken"})
    assert r.status_code == 400 and words in r.json()["detail"] and "None" not in r.json()["detail"]
    assert str(ckpt) in r.json()["detail"]
    assert client.get("/api/checkpoints").json() == [{"name": "broken", "arch": None}]


def test_a_growing_recording_downloads_as_a_consistent_prefix(client, session):
    """A live run's .rrd grows while it is sent: each download is the file as it was at the request."""
    recordings = session.config.recordings
    recordings.mkdir(parents=True, exist_ok=True)
    path = recordings / "live.rrd"
    path.write_bytes(b"RRF2" + bytes(2 << 20))
    stop = threading.Event()

    def grow() -> None:  # 16 KiB per millisecond, at most 16 MiB in all
        with path.open("ab") as f:
            for _ in range(1024):
                if stop.wait(0.001):
                    return
                f.write(bytes(range(256)) * 64)
                f.flush()

    writer = threading.Thread(target=grow)
    with serve(client.app) as base, httpx.Client(base_url=base, timeout=10) as http:
        writer.start()
        try:
            bodies = []
            for _ in range(2):
                r = http.get("/api/recordings/live.rrd")
                assert r.status_code == 200 and int(r.headers["content-length"]) == len(r.content)
                bodies.append(r.content)
        finally:
            stop.set()
            writer.join()
    final = path.read_bytes()
    assert all(len(b) >= 2 << 20 and final.startswith(b) for b in bodies)


def test_an_oversized_body_is_refused_before_it_is_read(client):
    """A 200 MB body took 28 s to refuse and stalled other requests; now the header decides."""
    with serve(client.app) as base:
        port = int(base.rsplit(":", 1)[1])
        with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
            t0 = time.monotonic()
            sock.sendall(
                b"POST /api/session/step HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                b"Content-Length: 200000000\r\n\r\n" + b" " * 65536
            )
            reply = b""
            while b"bytes" not in reply and (part := sock.recv(4096)):
                reply += part
            took = time.monotonic() - t0
        assert reply.startswith(b"HTTP/1.1 413") and b"request body over 65536 bytes" in reply and took < 2
        with httpx.Client(base_url=base, timeout=30) as http:
            chunked = http.post("/api/session/start", content=iter([b" " * 50_000] * 3))
            assert chunked.status_code == 413  # no Content-Length: counted as it arrives
            assert http.put("/api/session/speed", json={"speed": "max"}).status_code == 200


def test_a_run_that_ended_carries_its_verdict(tmp_path):
    session = Session(stand_in_factory(time_limit=5), SessionConfig(recordings=tmp_path / "recordings"))
    app = create_app(session, Catalog(dirs=(tmp_path / "checkpoints",)), viser_port=8080, results=tmp_path)
    try:
        with TestClient(app) as client:
            assert client.get("/api/session").json()["verdict"] is None
            client.post("/api/session/start", json={"seed": 1})
            wait_for(lambda: client.get("/api/session").json()["state"] != "running", timeout=300.0)
            st = client.get("/api/session").json()
            v = st["verdict"]
            assert st["state"] == "ended" and v["success"] is False and v["end_reason"] == "time_limit"
            assert v["phases"] == ["P0"] and v["tool_seated"] is True and v["wipe_completion"] == 0.0
            assert v["summary"] == "failure · time limit · wiped 0.0 % · P0 · 0.2 s"
    finally:
        session.close()
        app.state.viewer.close()
