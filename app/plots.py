"""Live uPlot plots in the viser panel, fed only by the control loop's TickRecords.

- route gate γ_{t,j} over the horizon j = 0..H-1 of the current chunk, k_t = argmax_k π_t(k)
  marked (Eq. 6; k_t = H means no transition inside the chunk);
- raw proposal c̃_t against accepted phase c_t over time (Eqs. 3-5), transitions and lineage
  (execution epoch) resets marked, the oracle's phase for reference;
- response deficit s_t, response ratio ρ_t and effective error ẽ_t over time (Eqs. 10-11);
- wipe completion 1 - dirt_remaining over the episode.

Ticks go into a fixed-size ring buffer (flat memory over any run length); :meth:`PlotPanel.refresh`
sends the plots, at most ``hz`` times per wall-clock second whatever the tick rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import viser
from viser import uplot

from app.throttle import Throttle
from tract_core.task_graph import WIPING_GRAPH, TaskGraph
from tract_core.telemetry import TickRecord

# one line under each plot, for someone who has not read the paper
CAPTIONS = {
    "gamma": "Chance that the phase has switched by query j of the current chunk; red dot: the switch k_t.",
    "phase": "Phase the policy proposes (orange) and the one the Manager accepted (blue); grey: the true "
    "phase. P0 reach, P1 grasp, P2 carry, P3 wipe, P4 inspect, P5 return.",
    "integrator": "How far the arm lags its command: s_t 0 keeps up, 1 stuck; ρ_t its response, "
    "ẽ_t the error (dots: they exist only on ticks the integrator updates).",
    "wipe": "Share of the dirt removed from the board so far.",
}
_FIELDS = ("t", "raw", "accepted", "oracle", "transition", "lineage", "s", "rho", "e_tilde", "wipe")
_COL = {name: i for i, name in enumerate(_FIELDS)}


@dataclass(frozen=True)
class PlotConfig:
    horizon: int = 30  # H
    capacity: int = 1800  # ticks kept (60 s at 30 Hz: one full episode)
    window: int = 600  # ticks shown by the time plots (20 s)
    tick_hz: float = 30.0  # control rate: an empty plot spans ``window`` ticks of it
    hz: float = 20.0  # refresh rate cap
    height: int = 130  # [px] per plot


class PlotPanel:
    """Four plots in the current GUI container; :meth:`push` each tick, :meth:`refresh` at will."""

    def __init__(
        self, gui: viser.GuiApi, config: PlotConfig | None = None, graph: TaskGraph = WIPING_GRAPH
    ) -> None:
        self.config = c = config or PlotConfig()
        self._buf = np.full((c.capacity, len(_FIELDS)), np.nan)
        self._n = 0  # ticks pushed since clear
        self._j = np.arange(c.horizon + 1, dtype=float)
        self._gamma = np.full(c.horizon + 1, np.nan)
        self._k = np.full(c.horizon + 1, np.nan)
        self._epoch: int | None = None
        self._dirty = False
        self._due = Throttle(self.config.hz)
        x = np.zeros(1)
        nan = np.full(1, np.nan)
        fixed = {"x": uplot.Scale(time=False, auto=True)}
        self.captions: dict[str, viser.GuiMarkdownHandle] = {}
        style = {"height": c.height, "padding": (12, 12, 0, 0)}  # room for the top y label
        phases = tuple(float(p) for p in range(graph.num_phases))
        self.gamma = gui.add_uplot(
            (self._j, self._gamma, self._k),
            (
                uplot.Series(label="query j"),
                uplot.Series(label="γ_t,j", stroke="#1f6feb", width=2),
                _points("k_t", "#d62728", 10),
            ),
            title="route gate γ_t,j over the chunk (k_t marked)",
            scales={**fixed, "y": uplot.Scale(range=(0.0, 1.05))},
            **style,
        )
        self.captions["gamma"] = gui.add_markdown(CAPTIONS["gamma"])
        self.phase = gui.add_uplot(
            (x, nan, nan, nan, nan, nan),
            (
                uplot.Series(label="t [s]"),
                uplot.Series(label="raw c̃_t", stroke="#ff7f0e", width=1.5),
                uplot.Series(label="accepted c_t", stroke="#1f6feb", width=2.5),
                uplot.Series(label="oracle", stroke="#999999", width=1, dash=(4.0, 4.0)),
                _points("transition", "#2ca02c", 9),
                _points("lineage reset", "#d62728", 7),
            ),
            title="raw proposal c̃_t vs accepted phase c_t",
            scales={**fixed, "y": uplot.Scale(range=(-0.3, graph.num_phases - 0.7))},
            axes=(
                uplot.Axis(),
                uplot.Axis(splits=phases, values=tuple(graph.names)),
            ),
            **style,
        )
        self.captions["phase"] = gui.add_markdown(CAPTIONS["phase"])
        self.integrator = gui.add_uplot(
            (x, nan, nan, nan),
            (
                uplot.Series(label="t [s]"),
                uplot.Series(label="s_t", stroke="#9467bd", width=2.5),
                _points("ρ_t", "#2ca02c", 4),  # undefined on reset ticks; a line would bridge them
                _points("ẽ_t", "#d62728", 3),
            ),
            title="response deficit s_t, response ρ_t, effective error ẽ_t",
            scales={**fixed, "y": uplot.Scale(range=(0.0, 1.05))},
            **style,
        )
        self.captions["integrator"] = gui.add_markdown(CAPTIONS["integrator"])
        self.wipe = gui.add_uplot(
            (x, nan),
            (uplot.Series(label="t [s]"), uplot.Series(label="wiped [%]", stroke="#17becf", width=2)),
            title="wipe completion",
            scales={**fixed, "y": uplot.Scale(range=(0.0, 100.0))},
            **style,
        )
        self.captions["wipe"] = gui.add_markdown(CAPTIONS["wipe"])

    def clear(self) -> None:
        self._buf[:] = np.nan
        self._n = 0
        self._gamma[:] = np.nan
        self._k[:] = np.nan
        self._epoch = None
        self._dirty = True

    def push(self, rec: TickRecord) -> None:
        """Copy this tick's numbers into the ring buffer (cheap; no message is sent)."""
        row = self._buf[self._n % self.config.capacity]
        sc = rec.scalars()
        row[_COL["t"]] = rec.time_s
        row[_COL["raw"]] = sc["raw_phase"]
        row[_COL["accepted"]] = sc["accepted_phase"]
        row[_COL["oracle"]] = sc["oracle_phase"]
        row[_COL["transition"]] = sc["accepted_phase"] if rec.transition else np.nan
        reset = self._epoch is not None and rec.epoch != self._epoch
        marker_y = sc["accepted_phase"] if np.isfinite(sc["accepted_phase"]) else 0.0  # A0 has no phase
        row[_COL["lineage"]] = marker_y if reset else np.nan
        row[_COL["s"]] = sc["s"]
        row[_COL["rho"]] = sc["rho"]
        row[_COL["e_tilde"]] = sc["e_tilde"]
        row[_COL["wipe"]] = 100.0 * (1.0 - sc["dirt_remaining"])
        self._epoch = rec.epoch
        if rec.gamma is not None:
            H = self.config.horizon
            self._gamma[:H] = rec.gamma[:H]
            self._k[:] = np.nan
            if rec.k_t is not None:
                self._k[int(rec.k_t)] = 1.0
        self._n += 1
        self._dirty = True

    def refresh(self, force: bool = False) -> bool:
        """Send the plots if new ticks arrived and the rate cap allows; returns whether it sent."""
        if not self._dirty or not self._due.due(force):
            return False
        self._dirty = False
        ordered = self._ordered()
        recent = ordered[-self.config.window :]
        t = recent[:, _COL["t"]]
        self.gamma.data = (self._j, self._gamma.copy(), self._k.copy())
        self.phase.data = (
            t,
            _col(recent, "raw"),
            _col(recent, "accepted"),
            _col(recent, "oracle"),
            _col(recent, "transition"),
            _col(recent, "lineage"),
        )
        self.integrator.data = (t, _col(recent, "s"), _col(recent, "rho"), _col(recent, "e_tilde"))
        self.wipe.data = (_col(ordered, "t"), _col(ordered, "wipe"))
        return True

    def _ordered(self) -> np.ndarray:
        """Buffered rows oldest first. Empty (a new run, a Reset): two rows without values at t = 0
        and at the window's length, so the x scale restarts at 0 instead of keeping the last run's
        range; never a NaN x, which would stick in uPlot's x scale and blank the plot for good."""
        cap = self.config.capacity
        if self._n == 0:
            empty = np.full((2, len(_FIELDS)), np.nan)
            empty[:, _COL["t"]] = (0.0, self.config.window / self.config.tick_hz)
            return empty
        if self._n <= cap:
            return self._buf[: self._n]
        return np.roll(self._buf, -(self._n % cap), axis=0)


def _col(a: np.ndarray, name: str) -> np.ndarray:
    return np.ascontiguousarray(a[:, _COL[name]])


def _points(label: str, color: str, size: float) -> uplot.Series:
    """A marker-only series, for values with gaps: uPlot breaks a line only at null, and the data
    arrive as Float64Arrays, whose NaN it joins across with a straight segment."""
    return uplot.Series(
        label=label,
        stroke="transparent",
        points=uplot.Series_Points(show=True, size=size, stroke=color, fill=color),
    )
