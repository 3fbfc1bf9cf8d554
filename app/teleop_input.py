"""Teleop input that is not a button: the keyboard shortcuts and the pointer's click-to-go.

:data:`SHORTCUTS` is the one table of keys: the viser panel registers a command (hotkey) per row
and lists them, the page's key handler (``web_static/app.js``) reads the rows from
``GET /api/teleop/controls`` and posts each to its JSON API endpoint. A key is never one of the
camera's (W A S D Q E, the arrows).

viser reports a scene click as a ray from the camera, and no scroll or drag stream (its scene
pointer events are ``click`` and ``rect-select`` only), so a click moves the target on the
horizontal plane through the target (:func:`ray_plane`) and the height comes from keys (U / M).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

AXES = {"x": 0, "y": 1, "z": 2}
MAX_STEP = 0.02  # [m] the largest nudge one request may ask for


@dataclass(frozen=True)
class Shortcut:
    key: str  # viser's hotkey name, and the page's KeyboardEvent.key upper-cased
    action: str  # what the panel dispatches on
    label: str  # what it does (panel list, command palette)
    endpoint: str  # the page posts it to /api/teleop/<endpoint>
    body: dict[str, Any] = field(default_factory=dict)  # with this body (the page adds its inputs)


def _move(key: str, axis: str) -> Shortcut:
    return Shortcut(key, axis, f"target {axis} by the step", "nudge", {"axis": axis})


SHORTCUTS: tuple[Shortcut, ...] = (
    _move("I", "+x"),
    _move("K", "-x"),
    _move("J", "+y"),
    _move("L", "-y"),
    _move("U", "+z"),
    _move("M", "-z"),
    Shortcut("G", "gripper", "open / close the gripper", "gripper"),
    Shortcut("P", "run", "run / pause the simulation", "run"),
    Shortcut("N", "next", "next phase", "label", {"event": "next"}),
    Shortcut("B", "rewipe", "re-wipe (P4->P2)", "label", {"event": "rewipe"}),
    Shortcut("O", "oracle", "take the oracle's suggestion", "label", {"event": "oracle"}),
    Shortcut("R", "record", "record a fresh episode", "record"),
    Shortcut("X", "stop", "stop the recording", "stop"),
    Shortcut("V", "save", "save the stopped episode", "save"),
    Shortcut("Z", "discard", "discard the episode", "discard"),
)
MOVES = {s.action: s.key for s in SHORTCUTS if s.endpoint == "nudge"}  # "+x" -> "I"


def shortcuts_markdown(shortcuts: Sequence[Shortcut] = SHORTCUTS) -> str:
    """The key list the panel shows (and docs/teleop.md quotes)."""
    return "\n".join(f"- **{s.key}** {s.label}" for s in shortcuts)


def move_delta(axis: str, step: float) -> np.ndarray:
    """The nudge of a move action ("+x" .. "-z"): ``step`` metres along that signed axis."""
    d = np.zeros(3)
    d[AXES[axis[1]]] = step if axis[0] == "+" else -step
    return d


def ray_plane(origin: Sequence[float], direction: Sequence[float], z: float) -> np.ndarray | None:
    """Where the ray o + s·d (s > 0) meets the horizontal plane at height z: s = (z − o_z) / d_z.

    None when it does not: d_z = 0 (parallel) or s <= 0 (the plane is behind the ray, e.g. a camera
    above it looking up).
    """
    o, d = np.asarray(origin, dtype=float), np.asarray(direction, dtype=float)
    if abs(d[2]) < 1e-9:
        return None
    s = (z - o[2]) / d[2]
    if s <= 0.0:
        return None
    hit = o + s * d
    hit[2] = z  # exactly on the plane, not z plus rounding
    return hit
