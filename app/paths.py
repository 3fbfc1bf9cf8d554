"""Files served by name (recordings, results, teleop datasets) are resolved, symlinks and ``..``
included, and must lie inside their folder: a symlink in ``recordings/`` to ``/etc/passwd`` serves
nothing."""

from __future__ import annotations

from pathlib import Path


def inside(folder: Path, name: str | Path) -> Path | None:
    """``folder / name`` with every symlink resolved, or None when that lies outside ``folder``."""
    root = Path(folder).resolve()
    path = (root / name).resolve()
    return path if path.is_relative_to(root) else None
