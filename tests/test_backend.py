"""The backend layer without Ray: item order, the local pool, and directories shipped to workers."""

from __future__ import annotations

import argparse
import operator
import sys
from dataclasses import replace

import pytest

from tract_core import backend
from tract_core.backend import Done, LocalBackend, Shipped, in_order, track
from tract_core.errors import UsageError


def test_in_order_releases_each_value_once_its_predecessors_arrived():
    done = (Done(i, f"v{i}") for i in (2, 0, 3, 1))
    assert list(in_order(done)) == ["v0", "v1", "v2", "v3"]


def test_the_progress_bar_notes_the_latest_item_and_counts_re_run_tasks(capsys):
    done = [Done(0, "a"), Done(1, "b", attempts=3)]
    assert list(track(iter(done), 2, "trials", "trial", describe=str.upper)) == done
    final = capsys.readouterr().err.split("\r")[-1]
    assert "2/2" in final and "B; retried 2" in final


@pytest.mark.parametrize("workers", [1, 2])
def test_local_backend_returns_every_item_once(workers):
    got = list(LocalBackend(workers).run(operator.neg, [1, 2, 3]))
    assert sorted((d.index, d.value, d.attempts) for d in got) == [(0, -1, 1), (1, -2, 1), (2, -3, 1)]


def test_a_shipped_directory_is_read_in_place_where_shared_and_unpacked_elsewhere(tmp_path):
    src = tmp_path / "ckpt" / "tract"
    src.mkdir(parents=True)
    (src / "model.safetensors").write_bytes(b"\x00weights")
    (tmp_path / "ckpt" / "act").mkdir()
    (tmp_path / "ckpt" / "act" / "model.safetensors").write_bytes(b"")  # not asked for: not shipped
    shipped = Shipped.of(tmp_path / "ckpt", ["tract"])
    assert shipped.local() == tmp_path / "ckpt"  # same files, sizes and times: shared storage
    elsewhere = replace(shipped, path=tmp_path / "not-on-this-worker")
    copy = elsewhere.local()
    assert copy != elsewhere.path and (copy / "tract" / "model.safetensors").read_bytes() == b"\x00weights"
    assert [p.name for p in copy.iterdir()] == ["tract"]
    (src / "model.safetensors").write_bytes(b"\x00retrained")  # the path exists but holds other files
    assert shipped.local() != shipped.path


def test_address_without_ray_backend_is_a_usage_error():
    args = argparse.Namespace(backend="local", address="auto", workers=1)
    with pytest.raises(UsageError, match="--address needs --backend ray"):
        backend.from_args(args)


def test_ray_backend_without_ray_installed_is_a_usage_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` meets without the extra
    with pytest.raises(UsageError, match=r"pip install 'tract\[ray\]'"):
        backend.from_args(argparse.Namespace(backend="ray", address=None, workers=1))
