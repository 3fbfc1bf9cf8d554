"""Crash-safe transactions on a directory tree: a lock, a staging folder and a redo journal.

Commit protocol (every mutation is one :func:`transaction` under ``.tract/lock``):

1. Recover: if ``.tract/journal.json`` exists, finish it (step 4); then delete ``.tract/staging``,
   which holds only files of transactions that never committed.
2. Stage: write every new or replaced file under ``.tract/staging/<id>/`` (:meth:`Transaction.stage`)
   and fsync it. Nothing visible has changed yet.
3. Commit: write the journal (the list of staged -> final moves and of obsolete files) to a temp
   file, fsync it and ``os.replace`` it to ``.tract/journal.json``. This rename is the commit point.
4. Apply: ``os.replace`` each staged file onto its final path, delete the obsolete files, delete
   the journal. Every step is idempotent, so step 1 can redo it after a crash.

A process killed at any moment therefore leaves either the previous tree (plus staging garbage that
the next lock removes) or a committed journal that the next lock, by any process, rolls forward.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

TRACT_DIR = ".tract"


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _apply_journal(root: Path) -> None:
    journal = root / TRACT_DIR / "journal.json"
    if not journal.exists():
        return
    todo = json.loads(journal.read_text())
    for staged, final in todo["moves"]:
        if (root / staged).exists():
            (root / final).parent.mkdir(parents=True, exist_ok=True)
            os.replace(root / staged, root / final)
    for rel in todo["deletes"]:
        path = root / rel
        path.unlink(missing_ok=True)
        with contextlib.suppress(OSError):  # keep non-empty directories
            path.parent.rmdir()
    journal.unlink()


@contextlib.contextmanager
def locked(root: Path) -> Iterator[None]:
    """Exclusive lock on ``root``, with recovery of any interrupted transaction (step 1)."""
    (root / TRACT_DIR).mkdir(parents=True, exist_ok=True)
    with open(root / TRACT_DIR / "lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            _apply_journal(root)
            shutil.rmtree(root / TRACT_DIR / "staging", ignore_errors=True)
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


class Transaction:
    """Stages files under ``.tract/staging/<id>/`` and commits them with one journal rename."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.dir = root / TRACT_DIR / "staging" / uuid.uuid4().hex
        self.dir.mkdir(parents=True)
        self.moves: list[tuple[Path, str]] = []
        self.deletes: list[str] = []

    def stage(self, final: str) -> Path:
        """A fresh path to write the new content of ``final`` (relative to the root) to."""
        path = self.dir / f"{len(self.moves):06d}{Path(final).suffix}"
        self.moves.append((path, final))
        return path

    def write_json(self, final: str, obj: dict) -> None:
        self.stage(final).write_text(json.dumps(obj, indent=4))

    def commit(self) -> None:
        """Steps 3 and 4: fsync the staged files, rename the journal into place, apply it."""
        targets = {final for _, final in self.moves}
        for path, _ in self.moves:
            _fsync(path)
        journal = {
            "moves": [[str(p.relative_to(self.root)), final] for p, final in self.moves],
            "deletes": sorted(set(self.deletes) - targets),
        }
        tmp = self.root / TRACT_DIR / "journal.json.tmp"
        tmp.write_text(json.dumps(journal))
        _fsync(tmp)
        os.replace(tmp, self.root / TRACT_DIR / "journal.json")
        _apply_journal(self.root)


@contextlib.contextmanager
def transaction(root: Path) -> Iterator[Transaction]:
    """One transaction on ``root`` (created if missing), under its lock; uncommitted files are dropped."""
    root.mkdir(parents=True, exist_ok=True)
    with locked(root):
        tx = Transaction(root)
        try:
            yield tx
        finally:
            shutil.rmtree(tx.dir, ignore_errors=True)
