"""`tract serve` listens on loopback only by default and refuses a taken port or a bad flag in one line."""

from __future__ import annotations

import os
import socket

import psutil
import pytest

from app.rerun_viewer import free_port
from tract_core.cli import main


@pytest.fixture
def taken():
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(1)
    yield sock.getsockname()[1]
    sock.close()


@pytest.mark.parametrize("flag", ["--port", "--viser-port"])
def test_taken_port_is_a_one_line_error(taken, flag, capsys, tmp_path):
    other = "--viser-port" if flag == "--port" else "--port"
    code = main(["serve", flag, str(taken), other, str(free_port()), "--recordings", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.count("\n") == 0
    assert f"cannot listen on 127.0.0.1:{taken}" in err and f"choose another with {flag}" in err


def test_bad_scene_is_a_one_line_error(capsys, tmp_path):
    code = main(["serve", "--scene", "tilted", "--port", str(free_port()), "--recordings", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "--scene must be fixed or randomized" in err


def test_default_binding_is_loopback_only(stack):
    ports = {stack.config.port, stack.config.viser_port}
    listening = [
        c.laddr
        for c in psutil.Process(os.getpid()).net_connections(kind="inet")
        if c.status == psutil.CONN_LISTEN and c.laddr.port in ports
    ]
    assert {a.port for a in listening} == ports
    assert all(a.ip == "127.0.0.1" for a in listening)
    assert stack.viser.get_port() == stack.config.viser_port


def test_a_checkpoint_whose_config_names_no_policy_is_a_one_line_error(capsys, tmp_path):
    (tmp_path / "ckpt").mkdir()
    (tmp_path / "ckpt" / "config.json").write_text('{"format": "tract-policy/1"}')
    code = main(["serve", "--checkpoint", str(tmp_path / "ckpt"), "--port", str(free_port())])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0
    assert err.endswith(
        f"{tmp_path / 'ckpt' / 'config.json'} declares no policy arch (expected a string at policy.arch)"
    )
