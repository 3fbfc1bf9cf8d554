"""Errors that the CLI reports as one line instead of a traceback."""

from __future__ import annotations

import json
from pathlib import Path


class UsageError(Exception):
    """Bad input from the user: `tract` prints the message on one line and exits with status 2."""


def read_json_object(path: Path) -> dict:
    """The JSON object in ``path``; a UsageError if the file is not valid JSON or not an object."""
    try:
        doc = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise UsageError(f"{path} is not valid JSON: {exc}") from exc
    if not isinstance(doc, dict):
        raise UsageError(f"{path} must hold a JSON object")
    return doc
