"""The uPlot plots show exactly the TickRecords' numbers, in order, in bounded memory."""

from __future__ import annotations

import numpy as np
import pytest
import viser

from app.plots import PlotConfig, PlotPanel
from app.rerun_viewer import free_port
from tract_core.telemetry import TickRecord

H = 30


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield s
    s.stop()


def record(t: int) -> TickRecord:
    k = t % (H + 1)
    accepted = t // 20
    return TickRecord(
        tick=t,
        time_s=t / 30,
        episode=0,
        variant="TF",
        epoch=t // 25,
        raw_phase=(t + 5) // 20,
        accepted_phase=accepted,
        transition=t > 0 and t % 20 == 0,
        gamma=(np.arange(H) >= k).astype(float),
        k_t=k,
        s=t / 100,
        rho=1 - t / 100,
        e_tilde=0.5,
        dirt_remaining=1 - t / 200,
    )


def test_plots_carry_the_records(server):
    panel = PlotPanel(server.gui, PlotConfig(horizon=H, capacity=50, window=40))
    records = [record(t) for t in range(80)]  # wraps the 50-tick ring buffer
    for rec in records:
        panel.push(rec)
    assert panel.refresh(force=True)
    assert not panel.refresh(force=True)  # nothing new: nothing sent

    _, gamma, k = panel.gamma.data
    last = records[-1]
    np.testing.assert_array_equal(gamma[:H], last.gamma)
    assert np.isnan(gamma[H]) and np.nanargmax(k) == last.k_t and np.isfinite(k).sum() == 1

    t, raw, accepted, _, transitions, lineage = panel.phase.data
    shown = records[-40:]
    np.testing.assert_allclose(t, [r.time_s for r in shown])
    np.testing.assert_array_equal(raw, [r.raw_phase for r in shown])
    np.testing.assert_array_equal(accepted, [r.accepted_phase for r in shown])
    assert [r.tick for r, m in zip(shown, transitions, strict=True) if np.isfinite(m)] == [40, 60]
    assert [r.tick for r, m in zip(shown, lineage, strict=True) if np.isfinite(m)] == [50, 75]

    _, s, rho, _ = panel.integrator.data
    np.testing.assert_allclose(s, [r.s for r in shown])
    np.testing.assert_allclose(rho, [r.rho for r in shown])

    t_all, wipe = panel.wipe.data
    assert len(t_all) == 50  # the whole buffer, oldest first
    np.testing.assert_allclose(wipe, [100 * (1 - r.dirt_remaining) for r in records[-50:]])


def test_variant_without_phases_plots_gaps(server):
    panel = PlotPanel(server.gui, PlotConfig(horizon=H))
    panel.push(TickRecord(tick=0, time_s=0.0, episode=0, variant="A0", dirt_remaining=1.0))
    panel.refresh(force=True)
    _, raw, accepted, *_ = panel.phase.data
    assert np.isnan(raw).all() and np.isnan(accepted).all()
    panel.clear()
    panel.refresh(force=True)
    t, s, *_ = panel.integrator.data
    assert np.isfinite(t).all() and np.isnan(s).all()  # never a NaN time: it would stick in uPlot's x scale


def test_a_cleared_panel_starts_its_time_axis_again_at_zero(server):
    """After a Reset the x range is 0 .. the window (20 s), not the last run's."""
    panel = PlotPanel(server.gui, PlotConfig(horizon=H, window=600))
    for t in range(900, 960):
        panel.push(record(t))
    panel.refresh(force=True)
    assert panel.phase.data[0][0] == pytest.approx(900 / 30)
    panel.clear()
    panel.refresh(force=True)
    for plot in (panel.phase, panel.integrator, panel.wipe):
        t, *values = plot.data
        assert list(t) == [0.0, 20.0] and all(np.isnan(v).all() for v in values)


def test_each_plot_has_a_one_line_explanation(server):
    panel = PlotPanel(server.gui, PlotConfig(horizon=H))
    assert set(panel.captions) == {"gamma", "phase", "integrator", "wipe"}
    phase = panel.captions["phase"].content
    assert all(f"P{i}" in phase for i in range(6)) and "\n" not in phase


def test_no_line_is_drawn_across_a_gap(server):
    """uPlot joins NaN (a Float64Array cannot hold its null) with a straight segment, so a series
    that has gaps, like ρ_t and ẽ_t on the integrator's reset ticks, must be drawn as points."""
    panel = PlotPanel(server.gui, PlotConfig(horizon=H))
    for t in range(60):
        rec = record(t)
        if t % 7 in (3, 4):  # an integrator reset: s_t = 0, ρ_t and ẽ_t undefined
            rec.s, rec.rho, rec.e_tilde = 0.0, None, None
        rec.oracle_phase = rec.accepted_phase
        panel.push(rec)
    panel.refresh(force=True)
    for plot in (panel.phase, panel.integrator, panel.wipe):
        for series, values in zip(plot.series[1:], plot.data[1:], strict=True):
            if series.get("stroke", "transparent") == "transparent":
                continue  # points only
            finite = np.flatnonzero(np.isfinite(values))
            inside = values[finite[0] : finite[-1] + 1] if finite.size else values[:0]
            assert np.isfinite(inside).all(), f"{series['label']} is a line with gaps"
