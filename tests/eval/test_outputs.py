"""`tract eval` writes its results atomically: a reader sees the old file or the new one, never half."""

from __future__ import annotations

import json

import pytest

from tract_core.eval.outputs import write_atomically


def test_a_reader_sees_the_old_file_until_the_new_one_is_complete(tmp_path):
    path = tmp_path / "protocol.json"
    path.write_text(json.dumps({"run": 1}))
    seen = []

    def write(tmp):
        tmp.write_text('{"run": 2, "half')  # what a reader would get from a plain write_text now
        seen.append(json.loads(path.read_text()))
        tmp.write_text(json.dumps({"run": 2}))

    write_atomically(path, write)
    assert seen == [{"run": 1}]
    assert json.loads(path.read_text()) == {"run": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["protocol.json"]


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "trials.parquet"
    path.write_bytes(b"old")

    def write(tmp):
        tmp.write_bytes(b"par")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomically(path, write)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["trials.parquet"]
