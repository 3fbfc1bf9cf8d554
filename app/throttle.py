"""A wall-clock rate cap, for the live view's sends (scene, board, plots, cameras, panels)."""

from __future__ import annotations

import math
import time


class Throttle:
    """At most ``hz`` times a wall-clock second: :meth:`due` is true (and counts) when the last
    counted call is at least 1/hz ago, or when ``force``d."""

    def __init__(self, hz: float) -> None:
        self.period = 1.0 / hz
        self._last = -math.inf

    def due(self, force: bool = False) -> bool:
        now = time.perf_counter()
        if force or now - self._last >= self.period:
            self._last = now
            return True
        return False
